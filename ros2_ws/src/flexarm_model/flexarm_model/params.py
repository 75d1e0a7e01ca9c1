"""Physical parameters of the arm, loaded from YAML and validated.

The field names are the paper's symbols (Table "Parameters"); units are SI
and stated in :data:`FIELDS`.
"""

from __future__ import annotations

import dataclasses
import math
from importlib import resources
from pathlib import Path
from typing import Any, Mapping

import yaml

#: field name -> (unit, meaning, must be strictly positive)
FIELDS: dict[str, tuple[str, str, bool]] = {
    "L": ("m", "link length", True),
    "rho": ("kg/m^3", "density of the link", True),
    "A": ("m^2", "cross-sectional area of the link", True),
    "E": ("Pa", "Young's modulus of the link", True),
    "I": ("m^4", "second moment of area of the link", True),
    "M": ("kg", "payload mass at the tip", False),
    "I_m": ("kg m^2", "hub inertia about the joint", True),
    "g": ("m/s^2", "gravity", False),
    "zeta": ("-", "structural damping ratio of each clamped mode", False),
    "theta_min": ("rad", "lower joint limit", False),
    "theta_max": ("rad", "upper joint limit", False),
}

RIG_PARAMS_PATH = Path(str(resources.files("flexarm_model") / "config" / "rig.yaml"))


class ParameterError(ValueError):
    """A parameter file or value is invalid; the message names the field."""


@dataclasses.dataclass(frozen=True)
class ArmParams:
    L: float = 4.5
    rho: float = 7850.0
    A: float = 6.84e-4
    E: float = 200e9
    I: float = 3.71e-7  # noqa: E741 - beam's second moment of area (physics notation)
    M: float = 20.0
    I_m: float = 30.0
    g: float = 9.81
    zeta: float = 0.01
    theta_min: float = 0.0
    theta_max: float = math.pi / 2

    def __post_init__(self) -> None:
        for name, (unit, meaning, positive) in FIELDS.items():
            raw = getattr(self, name)
            try:
                value = float(raw)
            except (TypeError, ValueError):
                raise ParameterError(f"parameter '{name}' ({meaning}, {unit}) must be a number, got {raw!r}") from None
            if not math.isfinite(value):
                raise ParameterError(f"parameter '{name}' ({meaning}, {unit}) must be finite, got {raw!r}")
            if positive and value <= 0.0:
                raise ParameterError(f"parameter '{name}' ({meaning}, {unit}) must be > 0, got {value}")
            if not positive and value < 0.0 and name not in ("theta_min", "theta_max"):
                raise ParameterError(f"parameter '{name}' ({meaning}, {unit}) must be >= 0, got {value}")
            object.__setattr__(self, name, value)
        if self.zeta >= 1.0:
            raise ParameterError(f"parameter 'zeta' (damping ratio) must be < 1, got {self.zeta}")
        if not self.theta_min < self.theta_max:
            raise ParameterError(
                f"parameters 'theta_min' < 'theta_max' required, got {self.theta_min} >= {self.theta_max}"
            )

    # Derived quantities, named as in the paper.
    @property
    def EI(self) -> float:
        """Bending stiffness [N m^2]."""
        return self.E * self.I

    @property
    def rhoA(self) -> float:
        """Mass per unit length [kg/m]."""
        return self.rho * self.A

    @property
    def m(self) -> float:
        """Mass of the link [kg]."""
        return self.rho * self.A * self.L

    @property
    def rigid_inertia(self) -> float:
        """Inertia of link plus payload about the joint, rigid [kg m^2] (hub excluded)."""
        return self.rhoA * self.L**3 / 3.0 + self.M * self.L**2

    def replace(self, **changes: Any) -> "ArmParams":
        """A validated copy with some fields changed."""
        unknown = set(changes) - set(FIELDS)
        if unknown:
            raise ParameterError(f"unknown parameter(s) {sorted(unknown)}; known: {sorted(FIELDS)}")
        return dataclasses.replace(self, **changes)

    def scaled(self, **factors: float) -> "ArmParams":
        """A copy with fields multiplied by factors, e.g. ``p.scaled(E=0.6, M=1.4)``."""
        return self.replace(**{k: getattr(self, k) * float(f) for k, f in factors.items()})

    def to_dict(self) -> dict[str, float]:
        return dataclasses.asdict(self)

    @classmethod
    def from_dict(cls, data: Mapping[str, Any], source: str = "<dict>") -> "ArmParams":
        if not isinstance(data, Mapping):
            raise ParameterError(f"{source}: expected a mapping of parameters, got {type(data).__name__}")
        unknown = set(data) - set(FIELDS)
        if unknown:
            raise ParameterError(f"{source}: unknown parameter(s) {sorted(unknown)}; known: {sorted(FIELDS)}")
        missing = set(FIELDS) - set(data)
        if missing:
            raise ParameterError(f"{source}: missing parameter(s) {sorted(missing)}")
        try:
            return cls(**dict(data))
        except ParameterError as exc:
            raise ParameterError(f"{source}: {exc}") from None


def load_params(path: str | Path | None = None) -> ArmParams:
    """Load and validate a parameter file (default: the rig)."""
    path = Path(path) if path is not None else RIG_PARAMS_PATH
    try:
        text = path.read_text()
    except OSError as exc:
        raise ParameterError(f"cannot read parameter file {path}: {exc}") from None
    try:
        data = yaml.safe_load(text)
    except yaml.YAMLError as exc:
        raise ParameterError(f"{path}: not valid YAML: {exc}") from None
    return ArmParams.from_dict(data or {}, source=str(path))


#: the paper's Table "Uncertainties": E, I, m, L and M each off by the same fraction
UNCERTAIN_PARAMS: tuple[str, ...] = ("E", "I", "m", "L", "M")


def perturbed(p: ArmParams, fraction: float, which=UNCERTAIN_PARAMS) -> ArmParams:
    """``p`` with each quantity named in ``which`` multiplied by exactly ``1 + fraction``.

    Names are :class:`ArmParams` fields (``E``, ``I``, ``L``, ``M``, ``I_m``, ``rho``,
    ``A``, ...) or the derived ``m`` (link mass ρAL), ``rhoA`` (mass per length) and
    ``EI``. The link mass is scaled once, never twice:

    * ``m`` named: the result's ρAL is ``(1 + fraction)`` times the nominal, whatever
      ``L`` does (ρ is set to m'/(A L')). With ``L`` also named (the paper's set), ρA
      is unchanged: at +20 % the beam is 1.2x longer and 1.2x heavier (not 1.44x);
    * ``rhoA`` named: ρ is scaled (m then follows ρA and L);
    * neither: ρ and A keep their values, so m follows L.

    ``m`` with ``rhoA`` (or with ``rho``/``A``) is refused: m = ρAL fixes one by the
    others. ``EI`` scales E. Used by the uncertainty table everywhere (flexarm_control.
    uncertainty, flexarm reproduce); domain randomisation draws per-field factors instead.
    """
    f = 1.0 + float(fraction)
    if not (math.isfinite(f) and f > 0.0):
        raise ParameterError(f"perturbation fraction {fraction} must be finite and > -1")
    names = tuple(which)
    known = set(FIELDS) | {"m", "rhoA", "EI"}
    unknown = [n for n in names if n not in known]
    if unknown:
        raise ParameterError(f"cannot perturb {unknown}; known: {sorted(known)}")
    if len(set(names)) != len(names):
        raise ParameterError(f"a quantity named twice in {names}")
    if "m" in names and ({"rhoA", "rho", "A"} & set(names)):
        raise ParameterError("perturb the link mass m or its density (rho, A, rhoA), not both: m = rho A L")
    if "EI" in names and "E" in names:
        raise ParameterError("perturb EI or E, not both")
    kw = {n: getattr(p, n) * f for n in names if n in FIELDS}
    if "EI" in names:
        kw["E"] = p.E * f
    if "rhoA" in names:
        kw["rho"] = p.rho * f
    if "m" in names and "L" not in names:
        kw["rho"] = p.rho * f  # m = rho A L with L kept
    # m and L both: rho A stays as it is, so m' = rho A (1 + fraction) L exactly
    return p.replace(**kw)
