"""Every bag reader of the repo reads zstd-compressed bags (the recorder's default, issue 16):
flexarm analyze, the replay Player, iter_bag on clean and crash-cut bags, rosbags' Reader."""

from __future__ import annotations

import json
import shutil

import pytest
from rosbags.rosbag2 import Reader
from test_analyze import write_bag

from flexarm_bag import bag_reader as R
from flexarm_bag import bag_writer as W
from flexarm_bag.replay import Player
from flexarm_tools import analyze as A


@pytest.fixture(scope="module")
def bags(tmp_path_factory):
    d = tmp_path_factory.mktemp("compressed")
    plain = d / "plain"
    write_bag(plain)
    zstd = d / "zstd"
    rec = W.BagRecorder(zstd, flush_period=0.05, compression="zstd")
    for topic, msgtype in R.bag_topics(plain).items():
        rec.add_topic(topic, msgtype)
    for m in R.iter_bag(plain):
        rec.put(m.topic, m.timestamp, m.data)
    rec.close()
    crash = d / "crash"
    shutil.copytree(zstd, crash)
    (crash / "metadata.yaml").unlink()  # what a crash leaves: no metadata, no summary needed
    return plain, zstd, crash


def _metrics(bag, tmp_path, capsys, name):
    assert A.main([str(bag), "--out", str(tmp_path / name), "--json", "--no-plots"]) == 0
    return json.loads(capsys.readouterr().out)["metrics"]


def test_analyze_gives_the_same_metrics_from_compressed_bags(bags, tmp_path, capsys):
    plain, zstd, crash = bags
    assert set(R.bag_compression(zstd)) == {"zstd"} and set(R.bag_compression(plain)) == {""}
    ref = _metrics(plain, tmp_path, capsys, "p")
    assert _metrics(zstd, tmp_path, capsys, "z") == ref
    assert _metrics(crash, tmp_path, capsys, "c") == ref


def test_readers_agree_message_for_message(bags):
    plain, zstd, crash = bags
    ref = [(m.topic, m.timestamp, m.data) for m in R.iter_bag(plain)]
    for bag in (zstd, crash):
        assert [(m.topic, m.timestamp, m.data) for m in R.iter_bag(bag)] == ref
    with Reader(zstd) as r:
        assert r.message_count == len(ref)
        assert sum(1 for _ in r.messages()) == len(ref)
    got = []
    Player(zstd, got.append, rate=1e5).run()
    assert [(m.topic, m.data) for m in got] == [(t, d) for t, _, d in ref]
