"""The hardware description: one file, read the same by every part; bad files refused."""

import math

import pytest

from flexarm_driver.hardware import HardwareError, load_hardware
from flexarm_model.linkage import moment_arm


def test_shipped_description_is_the_rig(tmp_path):
    hw = load_hardware()
    # docs/wire_format.md: encoder TPDO 0x181, load cell 0x182, valve 0x210, torque 0x211, 18-bit encoder
    assert (hw.wire.encoder_id, hw.wire.load_cell_id, hw.wire.valve_id, hw.wire.torque_id) == (
        0x181,
        0x182,
        0x210,
        0x211,
    )
    assert hw.wire.encoder_counts_per_rev == 2**18
    assert hw.linkage.kind == "triangle"
    # r(theta) of the triangle at theta = 0 from the pivots by hand: |OA x OB| / |AB|
    ax, az = hw.linkage.base_pivot
    bx, bz = hw.linkage.link_pivot
    r = abs(ax * bz - az * bx) / math.hypot(bx - ax, bz - az)
    assert float(moment_arm(0.0, hw.linkage)) == pytest.approx(r, rel=1e-9)


@pytest.mark.parametrize(
    "text, why",
    [
        ("wire: {encoder_id: 0x181, load_cell_id: 0x181}\n", "distinct"),
        ("wire: {encoder_idd: 1}\n", "unknown wire keys"),
        ("linkage: {kind: lever}\n", "triangle"),
        ("linkage: {base_pivot: [0.1]}\n", "pairs"),
        ("valves: {}\n", "unknown sections"),
        ("[1, 2]\n", "mapping"),
        ("wire: {encoder_id: [\n", "cannot read"),
    ],
)
def test_bad_description_is_refused_with_the_reason(tmp_path, text, why):
    f = tmp_path / "hw.yaml"
    f.write_text(text)
    with pytest.raises(HardwareError, match=why):
        load_hardware(f)


def test_missing_file_is_refused(tmp_path):
    with pytest.raises(HardwareError, match="cannot read"):
        load_hardware(tmp_path / "none.yaml")
