"""What the validation runs: the plant check's input schedule and :class:`Settings`
(:func:`full_settings`, :func:`quick_settings` for ``--quick``)."""

from __future__ import annotations

from dataclasses import dataclass, replace
from pathlib import Path
from typing import Optional, Tuple


P_S_DEFAULT = 10e6
"""Supply pressure of Table 1 (Pa); the plant check reports \\|P_L\\| / P_s."""


@dataclass(frozen=True)
class Segment:
    """From ``time`` (s) on, the plant's inputs are ``u`` (A) and ``F_ext`` (N)."""

    time: float
    u: float
    F_ext: float


PLANT_SCHEDULE: Tuple[Segment, ...] = (
    Segment(0.00, 0.01, 0.0),        # extend (about the paper's current level)
    Segment(0.03, -0.02, 0.0),       # retract, twice as fast
    Segment(0.06, 0.005, 0.0),       # small positive current
    Segment(0.09, 0.0, -30e3),       # valve closed, 30 kN load step: P_L peaks at 0.93 P_s
    Segment(0.16, 0.01, -30e3),      # extend against the load (sqrt(P_s - P_L) ~ 0.7 sqrt(P_s))
    Segment(0.20, -0.01, -30e3),     # retract under load (sqrt(P_s + P_L) > sqrt(P_s))
    Segment(0.24, 0.0, 0.0),         # load released, valve closed: P_L swings negative
    Segment(0.27, 0.02, 0.0),        # large positive current
)
"""Piecewise-constant inputs of the plant check (breakpoints on the 1e-3 s grid).

The 30 kN step load with the valve closed compresses the locked oil column: the
hydraulic mode (about 500 rad/s at 200 kg, damping ratio about 0.1) rings, and its first
pressure peak is about 1.7 times the static load pressure 30 kN / Omega = 0.54 P_s,
i.e. 0.93 P_s. Pushing the piston against the spring with the valve open would need
u * t of about 1.9 A s to reach 0.9 P_s (the flow vanishes as P_L -> P_s), far beyond
the currents of order 0.01 A the paper uses."""


@dataclass(frozen=True)
class Settings:
    """What :func:`run_validation` does. :func:`full_settings` / :func:`quick_settings`."""

    fmu_dir: Path = Path("fmus")
    scenario: Path = Path("scenarios/paper_step_200kg.toml")
    pid_scenario: Optional[Path] = Path("scenarios/paper_step_200kg_pid.toml")
    plant_fmu: Optional[Path] = None
    """An FMI 2.0 co-simulation plant replacing ``fmus/EhssPlant.fmu`` in checks 2-4
    (same variable names as ours); validated in check 1 as well."""
    build: bool = True
    rtol: float = 1e-10
    # check 2
    plant_steps: Tuple[float, ...] = (1e-5, 1e-4, 1e-3)
    plant_stop: float = 0.3
    plant_schedule: Tuple[Segment, ...] = PLANT_SCHEDULE
    plant_mass: float = 200.0
    plant_tolerance: float = 1e-6
    plant_min_pressure_ratio: float = 0.9
    # check 3
    masses: Tuple[float, ...] = (20.0, 135.0, 250.0)
    steps: Tuple[float, ...] = (2e-3, 1e-3, 5e-4, 2.5e-4, 1.25e-4, 6.25e-5)
    stop: float = 1.5
    asymptotic_max_step: float = 5e-4
    """Steps above this are outside the asymptotic range (the sampled SMC chatters at 1e-3
    s and settles late at 2e-3 s, model notes): they are reported, not checked."""
    order_band: Tuple[float, float] = (0.75, 1.5)
    chatter_after: float = 0.02
    shipped_config: bool = True
    """Also run the scenario as shipped (measured acceleration in s) at the finest step."""
    # check 4
    pid_K_i: float = 5.0
    pid_steps: Tuple[float, ...] = (1e-3, 5e-4, 2.5e-4, 1.25e-4, 6.25e-5)
    quick: bool = False


def full_settings(**changes) -> Settings:
    """The full study (what ``ehss-fmi validate`` runs)."""
    return replace(Settings(), **changes)


def quick_settings(**changes) -> Settings:
    """The reduced CI form (``--quick``): 20 and 250 kg, three steps, 0.3 s."""
    base = Settings(plant_stop=0.3, masses=(20.0, 250.0), steps=(5e-4, 2.5e-4, 1.25e-4), stop=0.3,
                    pid_steps=(5e-4, 2.5e-4, 1.25e-4), quick=True)
    return replace(base, **changes)
