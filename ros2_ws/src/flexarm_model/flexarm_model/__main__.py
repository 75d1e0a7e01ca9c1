"""Command line of the beam model: ``python -m flexarm_model {info,simulate}``."""

from __future__ import annotations

import argparse
import csv
import json
import math
import sys
from pathlib import Path

import numpy as np

from .arm import DEFAULT_DT, DEFAULT_N_MODES, ArmModel
from .params import ParameterError, load_params


def model_report(params_path: str | None, n_modes: int) -> dict:
    p = load_params(params_path)
    model = ArmModel(p, n_modes=max(n_modes, 5))
    mats = model.matrices
    # Eigenfrequencies of the whole arm with the hub free (hub inertia I_m): the
    # rigid mode is the zero eigenvalue.
    lam = np.linalg.eigvals(np.linalg.solve(mats.mass, mats.stiffness)).real
    hub_free = np.sort(np.sqrt(np.clip(lam, 0.0, None)))[1:] / (2 * math.pi)
    return {
        "params_file": str(params_path) if params_path else "rig (default)",
        "n_modes": model.n_modes,
        "natural_frequencies_hz": [float(v) for v in model.modes.frequencies_hz[:5]],
        "hub_free_frequencies_hz": [float(v) for v in hub_free[:5]],
        "static_tip_deflection_m": float(model.static_tip_deflection(0.0)),
        "static_root_moment_Nm": float(model.outputs(model.equilibrium(0.0), model.holding_torque(0.0)).root_moment),
        "holding_torque_Nm": float(model.holding_torque(0.0)),
        "rigid_inertia_kgm2": float(p.rigid_inertia),
        "hub_inertia_kgm2": float(p.I_m),
        "beam_mass_kg": float(p.m),
        "bending_stiffness_Nm2": float(p.EI),
    }


def cmd_info(args) -> int:
    rep = model_report(args.params, args.modes)
    if args.json:
        print(json.dumps(rep, indent=2))
        return 0
    print(f"flexarm beam model ({rep['params_file']}, {rep['n_modes']} modes)")
    print("  natural frequencies, hub held [Hz]: " + ", ".join(f"{f:.3f}" for f in rep["natural_frequencies_hz"]))
    print("  natural frequencies, hub free [Hz]: " + ", ".join(f"{f:.3f}" for f in rep["hub_free_frequencies_hz"]))
    print(f"  static tip deflection at theta=0:  {rep['static_tip_deflection_m']:.5f} m")
    print(f"  static root moment EI w''(0):      {rep['static_root_moment_Nm']:.1f} N m")
    print(f"  holding torque at theta=0:         {rep['holding_torque_Nm']:.1f} N m")
    print(f"  rigid inertia (link + payload):    {rep['rigid_inertia_kgm2']:.2f} kg m^2")
    print(f"  hub inertia I_m:                   {rep['hub_inertia_kgm2']:.2f} kg m^2")
    print(f"  link mass:                         {rep['beam_mass_kg']:.2f} kg")
    return 0


def read_torque_csv(path: str) -> tuple[np.ndarray, np.ndarray]:
    """Read a `t,tau` CSV (header required, t strictly increasing, finite)."""
    try:
        with open(path, newline="") as fh:
            rows = list(csv.reader(fh))
    except OSError as exc:
        raise ValueError(f"cannot read torque file {path}: {exc}") from None
    if not rows or [c.strip() for c in rows[0][:2]] != ["t", "tau"]:
        raise ValueError(f"{path}: first line must be the header 't,tau'")
    t, tau = [], []
    for lineno, row in enumerate(rows[1:], start=2):
        if not row or all(not c.strip() for c in row):
            continue
        try:
            a, b = float(row[0]), float(row[1])
        except (ValueError, IndexError):
            raise ValueError(f"{path}:{lineno}: expected two numbers 't,tau', got {row!r}") from None
        if not (math.isfinite(a) and math.isfinite(b)):
            raise ValueError(f"{path}:{lineno}: non-finite value in {row!r}")
        if t and a <= t[-1]:
            raise ValueError(f"{path}:{lineno}: time must increase strictly ({a} after {t[-1]})")
        t.append(a)
        tau.append(b)
    if not t:
        raise ValueError(f"{path}: no samples")
    return np.array(t), np.array(tau)


def cmd_simulate(args) -> int:
    p = load_params(args.params)
    model = ArmModel(p, n_modes=args.modes, dt=args.dt)
    t_in, tau_in = read_torque_csv(args.torque)
    theta0 = math.radians(args.theta0_deg)
    duration = args.duration if args.duration is not None else float(t_in[-1])
    n = int(round(duration / model.dt))
    t = np.arange(n + 1) * model.dt
    # zero-order hold of the recorded torque: the last sample at or before t
    idx = np.clip(np.searchsorted(t_in, t[:-1] + 1e-12, side="right") - 1, 0, None)
    tau = np.where(t[:-1] < t_in[0], tau_in[0], tau_in[idx])
    X = model.simulate(model.equilibrium(theta0), tau)
    tau_out = np.append(tau, tau[-1] if tau.size else model.holding_torque(theta0))
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    with open(out, "w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(["t", "theta", "theta_dot", "tip_deflection", "tip_deflection_rate", "root_moment", "tau"])
        for k in range(0, n + 1, args.every):
            o = model.outputs(X[k], tau_out[k])
            w.writerow(
                [
                    f"{t[k]:.6f}",
                    f"{o.theta:.9g}",
                    f"{o.theta_dot:.9g}",
                    f"{o.tip_deflection:.9g}",
                    f"{o.tip_deflection_rate:.9g}",
                    f"{o.root_moment:.9g}",
                    f"{tau_out[k]:.9g}",
                ]
            )
    last = model.outputs(X[-1], tau_out[-1])
    print(
        f"simulated {duration:.3f} s from theta0 = {args.theta0_deg} deg: final theta = "
        f"{math.degrees(last.theta):.3f} deg, tip deflection = {last.tip_deflection * 1e3:.2f} mm -> {out}"
    )
    return 0


def build_parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(prog="python -m flexarm_model", description=__doc__)
    sub = ap.add_subparsers(dest="cmd", required=True)
    info = sub.add_parser("info", help="modal figures of a parameter file")
    info.add_argument("--params", help="parameter YAML (default: the rig)")
    info.add_argument("--modes", type=int, default=DEFAULT_N_MODES)
    info.add_argument("--json", action="store_true", help="print one JSON object")
    info.set_defaults(func=cmd_info)
    sim = sub.add_parser("simulate", help="apply a torque profile (CSV t,tau) from equilibrium")
    sim.add_argument("--torque", required=True, help="CSV with header t,tau (s, N m), held between samples")
    sim.add_argument("--out", required=True, help="output CSV")
    sim.add_argument("--theta0-deg", type=float, default=0.0, help="initial angle (static equilibrium) [deg]")
    sim.add_argument("--duration", type=float, help="seconds to simulate (default: last torque sample)")
    sim.add_argument("--params", help="parameter YAML (default: the rig)")
    sim.add_argument("--modes", type=int, default=DEFAULT_N_MODES)
    sim.add_argument("--dt", type=float, default=DEFAULT_DT)
    sim.add_argument("--every", type=int, default=1, help="write every k-th step")
    sim.set_defaults(func=cmd_simulate)
    return ap


def main(argv=None) -> int:
    args = build_parser().parse_args(argv)
    try:
        return args.func(args)
    except (ParameterError, ValueError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
