"""Servo valve + single-acting cylinder of the rig (the simulator's hydraulic actuator mode).

Model (states: spool position x_v in [-1, 1] of full stroke, its rate, chamber pressure p):

* spool: second order, x_v'' = w_v^2 (u - x_v) - 2 zeta_v w_v x_v', u the command in
  [-1, 1] (+-10 V), spool position clipped to [-1, 1];
* flow through the metering edges (zero-lap 4/3 valve, only port A used, port B
  plugged): turbulent orifice law Q = Q_N x_v sqrt(dp / dp_N) with dp = p_s - p
  for x_v > 0 (P -> A) and dp = p - p_t for x_v < 0 (A -> T), plus laminar leakage
  across the lands C_l (p_s - p) - C_l (p - p_t) (why: it is what makes a real
  valve drift at null, and the force loop must live with it);
* chamber: p' = beta / V(s) (Q - A_p s'), V = V_dead + A_p s, pressure kept within
  [p_vapour, p_relief] (cavitation / relief valve);
* force on the link (what the load cell on the rod reads): F = p A_p - F_friction
  + F_endstop; push-only because the rod side is vented (single-acting), so F < 0
  only through friction or the end stop; friction = Coulomb (tanh-regularised) +
  viscous; the end stops are stiff spring-dampers at s = 0 and s = stroke_max.

Integration: the hydraulics are stiff next to the 1 ms arm step (80 Hz spool, chamber
time constants of a few ms), so :meth:`HydraulicActuator.step` sub-steps them with
semi-implicit Euler at ``substeps`` per call, with the rod motion interpolated
linearly over the step from the arm state at its start; it returns the mean force
over the step, which the arm then holds (ZOH) for its own step.

Every parameter in :class:`HydraulicParams` says where its value comes from.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from typing import Any, Mapping

from .linkage import DEFAULT_GEOMETRY, LinkageGeometry, moment_arm, stroke

__all__ = ["HydraulicParams", "HydraulicState", "HydraulicActuator", "HydraulicsError", "LPM"]

LPM = 1e-3 / 60.0  # one litre per minute [m^3/s]
BAR = 1e5


class HydraulicsError(ValueError):
    """Invalid hydraulic parameters or input."""


@dataclass(frozen=True)
class HydraulicParams:
    """Hydraulic parameters (SI).  Sources / reasoning for each value:"""

    #: supply pressure [Pa]: 140 bar, a common power-unit setting; with the default
    #: linkage the holding pressure peaks at 62 bar (theta = 0), a 2.3x margin
    #: (linkage.check_supply_pressure), and p ~ p_s/2 at hold keeps both metering
    #: edges usable (symmetric raise/lower authority).
    supply_pressure: float = 140 * BAR
    #: tank (return-line) pressure [Pa]: ~2 bar back-pressure of a return filter.
    tank_pressure: float = 2 * BAR
    #: nominal flow [m^3/s] at the catalogue valve drop: 4WRPEH 6 comes in 2/4/12/15/
    #: 24/40 l/min; 12 l/min gives ~10x the flow of the fastest planned move
    #: (5 deg/s * r 0.24 m * A_p = 1.2 l/min) for force-loop authority.
    nominal_flow: float = 12 * LPM
    #: pressure drop per metering edge at nominal flow [Pa]: Rexroth rates the valve
    #: at 70 bar total drop, i.e. 35 bar per edge.
    nominal_edge_drop: float = 35 * BAR
    #: spool natural frequency [Hz]: 4WRPEH 6 data sheet (RE 29035) shows a -90 deg
    #: phase frequency around 80-120 Hz at small amplitude; 80 Hz is the conservative end.
    valve_bandwidth_hz: float = 80.0
    #: spool damping ratio [-]: typical fit of a proportional valve's response.
    valve_damping: float = 0.7
    #: laminar leakage per land [m^3/(s Pa)]: ~0.1 l/min at 70 bar, the order of the
    #: data sheet's zero-lap leakage for the size-6 valve.
    leakage: float = 0.1 * LPM / (70 * BAR)
    #: effective bulk modulus [Pa]: mineral oil 1.4-1.6 GPa, derated for hoses and
    #: entrained air (the usual design value 1.2 GPa).
    bulk_modulus: float = 1.2e9
    #: dead volume on the piston side [m^3]: ~1 m of 10 mm hose (0.08 l) + valve
    #: and cylinder ports.
    dead_volume: float = 1.0e-4
    #: Coulomb friction of piston + rod seals [N]: ~1 % of the 13.5 kN full force of a
    #: 35 mm bore at 140 bar (seal makers quote 1-3 %).
    coulomb_friction: float = 150.0
    #: viscous friction [N s/m]: seal/oil-film estimate; small next to the valve's
    #: flow-pressure damping.
    viscous_friction: float = 2000.0
    #: velocity scale of the tanh-regularised Coulomb friction [m/s].
    friction_velocity: float = 1e-3
    #: end-stop stiffness [N/m] and damping [N s/m] at s = 0 and s = stroke_max
    #: (steel on steel through the cushion, softened to stay stable at 1 ms).
    endstop_stiffness: float = 5e7
    endstop_damping: float = 2e4
    #: relief valve setting [Pa] (10 % above supply) and vapour pressure floor [Pa].
    relief_pressure: float = 154 * BAR
    vapour_pressure: float = 0.0
    #: sub-steps per arm step (0.1 ms at 1 kHz resolves the 80 Hz spool).
    substeps: int = 10

    def __post_init__(self) -> None:
        for f in dataclasses.fields(self):
            v = getattr(self, f.name)
            if f.name == "substeps":
                if not (isinstance(v, int) and 1 <= v <= 1000):
                    raise HydraulicsError(f"substeps must be an integer in [1, 1000], got {v!r}")
                continue
            if not isinstance(v, (int, float)) or not math.isfinite(v):
                raise HydraulicsError(f"hydraulic parameter {f.name} must be finite, got {v!r}")
            if v < 0 or (
                v == 0
                and f.name
                not in ("vapour_pressure", "tank_pressure", "leakage", "coulomb_friction", "viscous_friction")
            ):
                raise HydraulicsError(f"hydraulic parameter {f.name} must be > 0, got {v!r}")
        if not self.tank_pressure < self.supply_pressure <= self.relief_pressure:
            raise HydraulicsError("need tank_pressure < supply_pressure <= relief_pressure")
        if self.valve_damping >= 5:
            raise HydraulicsError("valve_damping must be < 5")

    @classmethod
    def from_dict(cls, d: Mapping[str, Any] | None) -> "HydraulicParams":
        if not d:
            return cls()
        names = {f.name for f in dataclasses.fields(cls)}
        unknown = set(d) - names
        if unknown:
            raise HydraulicsError(f"unknown hydraulic keys: {sorted(unknown)}")
        return cls(**{k: (int(v) if k == "substeps" else float(v)) for k, v in d.items()})


@dataclass
class HydraulicState:
    spool: float = 0.0  # x_v, fraction of full spool stroke [-]
    spool_rate: float = 0.0  # [1/s]
    pressure: float = 0.0  # piston-side chamber pressure [Pa, absolute above tank ref]


class HydraulicActuator:
    """Valve + cylinder + linkage: spool command in, rod force on the link out."""

    def __init__(self, params: HydraulicParams = HydraulicParams(), geometry: LinkageGeometry = DEFAULT_GEOMETRY):
        self.p = params
        self.g = geometry
        self.area = geometry.piston_area
        self.state = HydraulicState(pressure=params.tank_pressure)
        self.stuck = False  # fault: spool frozen where it is, whatever the command
        self.last_force = 0.0
        self._wv = 2 * math.pi * params.valve_bandwidth_hz
        self._kq = params.nominal_flow / math.sqrt(params.nominal_edge_drop)

    # --- pieces (public for tests) -------------------------------------------------
    def flow(self, spool: float, pressure: float) -> float:
        """Net flow into the chamber [m^3/s] at a spool position and chamber pressure."""
        p = self.p
        if spool >= 0.0:
            q = self._kq * spool * math.sqrt(max(p.supply_pressure - pressure, 0.0))
        else:
            q = self._kq * spool * math.sqrt(max(pressure - p.tank_pressure, 0.0))
        q += p.leakage * (p.supply_pressure - pressure) - p.leakage * (pressure - p.tank_pressure)
        return q

    def friction(self, s_dot: float) -> float:
        p = self.p
        return p.coulomb_friction * math.tanh(s_dot / p.friction_velocity) + p.viscous_friction * s_dot

    def endstop(self, s: float, s_dot: float) -> float:
        p = self.p
        if s < 0.0:
            return p.endstop_stiffness * (-s) - p.endstop_damping * min(s_dot, 0.0)
        if s > self.g.stroke_max:
            return -p.endstop_stiffness * (s - self.g.stroke_max) - p.endstop_damping * max(s_dot, 0.0)
        return 0.0

    def rod_force(self, pressure: float, s: float, s_dot: float) -> float:
        """Force the rod puts on the link [N] (= load-cell reading)."""
        return (pressure - self.p.tank_pressure) * self.area - self.friction(s_dot) + self.endstop(s, s_dot)

    def hold(self, theta: float, holding_torque: float) -> None:
        """Set the state that holds the arm at rest (spool centred, pressure from torque)."""
        r = float(moment_arm(theta, self.g))
        p = self.p.tank_pressure + holding_torque / (r * self.area)
        if not (self.p.tank_pressure <= p <= self.p.supply_pressure):
            raise HydraulicsError(
                f"holding {holding_torque:.0f} N m at theta {theta:.3f} rad needs {p / BAR:.1f} bar, "
                f"outside [tank, supply]"
            )
        self.state = HydraulicState(spool=0.0, spool_rate=0.0, pressure=p)
        self.last_force = self.rod_force(p, float(stroke(theta, self.g)), 0.0)

    def step(self, command: float, theta: float, theta_dot: float, dt: float) -> float:
        """Advance dt with the spool command held; return the mean rod force [N]."""
        if not math.isfinite(command):
            raise HydraulicsError(f"spool command must be finite, got {command!r}")
        if not (math.isfinite(theta) and math.isfinite(theta_dot) and dt > 0):
            raise HydraulicsError("theta, theta_dot must be finite and dt > 0")
        u = min(max(command, -1.0), 1.0)
        p = self.p
        st = self.state
        n = p.substeps
        h = dt / n
        r = float(moment_arm(theta, self.g))
        s0 = float(stroke(theta, self.g))
        s_dot = r * theta_dot
        wv, zv = self._wv, p.valve_damping
        f_sum = 0.0
        for k in range(n):
            s = s0 + s_dot * (k + 0.5) * h
            if not self.stuck:
                # Semi-implicit Euler: rate first, then position with the new rate.
                st.spool_rate += h * (wv * wv * (u - st.spool) - 2 * zv * wv * st.spool_rate)
                st.spool += h * st.spool_rate
                if st.spool > 1.0 or st.spool < -1.0:
                    st.spool = min(max(st.spool, -1.0), 1.0)
                    st.spool_rate = 0.0
            else:
                st.spool_rate = 0.0
            vol = p.dead_volume + self.area * min(max(s, 0.0), self.g.stroke_max)
            q = self.flow(st.spool, st.pressure)
            # Implicit in the pressure's own leakage/orifice stiffness would be nicer;
            # 0.1 ms is already well below the chamber time constant (checked in tests).
            st.pressure += h * p.bulk_modulus / vol * (q - self.area * s_dot)
            st.pressure = min(max(st.pressure, p.vapour_pressure), p.relief_pressure)
            f_sum += self.rod_force(st.pressure, s, s_dot)
        self.last_force = f_sum / n
        return self.last_force

    def torque(self, theta: float, force: float) -> float:
        """Hub torque [N m] of a rod force [N] at theta."""
        return float(moment_arm(theta, self.g)) * force
