"""What a scene declares for the calibration and the sim-to-real gap diagnosis: one typed object per scene.

A scene that can be diagnosed sets :attr:`warpdem.scenes.scene.Scene.diagnosis` to a :class:`Diagnosis` in its
own module. Everything :mod:`warpdem.calibration.gap` needs to know about the scene is read from it, so a new
scene is its module and its line in :data:`warpdem.scenes.scene.SCENES`:

- :attr:`Diagnosis.observables` — the results a real-data file may name (:class:`Observable`: unit, meaning,
  vector length, path stage, the values a measurement can have, the measurement CV where the study states one,
  and how a derived result is computed from the scene's own);
- :attr:`Diagnosis.contacts` — the calibrated contact properties its results depend on (the re-fit and
  shared-factor hypotheses, :class:`ContactHypotheses`), and whether it has a stiffness scale;
- :attr:`Diagnosis.setup` — the set-up values of its test tried as hypotheses (:class:`Setup`: prior and the
  rig measurement that checks each), :attr:`Diagnosis.setup_missing` those it has no parameter for, and
  :attr:`Diagnosis.test_setup` the parameters a real-data file should give (else the preset's);
- :attr:`Diagnosis.selftest` — its withheld-cause check (:class:`SelftestCase`);
- :attr:`Diagnosis.mechanisms` — what its geometry offers an unmodelled effect (:data:`MECHANISMS`); an effect
  names the mechanisms it needs, so the effects a scene supports follow from both declarations. Declared, not
  read from a built scene's :class:`~warpdem.scenes.scene.SceneOutputs`: the effects of a scene are needed
  before anything is built (the listing, a diagnosis' candidates, refusing an effect), and the outputs do not
  tell a ground the granules fall onto from a plate they roll on (every scene publishes its ground height); the
  outputs check the declaration instead (:attr:`Mechanism.published`, on every scene at ``tiny`` in the tests).

The types are plain data (this module imports nothing of the calibration layer above it).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace
from typing import Any, Callable

PATH_STAGES = ("groove filling", "conveying", "outlet", "free fall", "ground")
"""The stages of the granules' path through a metering device, in order: the stage an observable measures
(:attr:`Observable.stage`) is one of them."""


@dataclass(frozen=True)
class Mechanism:
    """Something a scene's geometry or measurement offers an effect (:data:`MECHANISMS`)."""

    meaning: str
    published: Callable[[Any], bool] | None = None
    """Holds for the :class:`~warpdem.scenes.scene.SceneOutputs` of a built scene that declares it (None: not
    visible in the outputs); the registry tests check it on every scene at ``tiny``."""


def _non_rotating_mesh(outputs) -> bool:
    """A mesh body of the scene that does not turn about an axis."""
    stage = outputs.mesh_stage
    return stage is not None and any(not (math.hypot(*k.axis_direction) > 0.0 and k.angular_speed != 0.0)
                                     for k in stage.kinematics)


MECHANISMS: dict[str, Mechanism] = {
    "ground_impact": Mechanism(
        "granules fall freely onto a ground plane, and the measurement reads how they land (a rebound, the cells "
        "they land in)", lambda o: o.ground_height is not None),
    "outlet": Mechanism("granules leave a device through an outlet opening above the ground",
                        lambda o: o.outlets is not None and o.ground_height is not None),
    "rotating_body": Mechanism("a mesh body turns about an axis (a shaft)", lambda o: len(o.rotating_bodies) > 0),
    "housing": Mechanism("fixed mesh bodies (a housing, a hopper) hold the granules on their path",
                         _non_rotating_mesh),
    "factory_fill": Mechanism("factories place the granules, drawing their sizes from a distribution",
                              lambda o: len(o.factories) > 0),
    "rolling_rest": Mechanism(
        "the measurement reads granules rolling to rest or resting in a pile on a support (a distance rolled, a "
        "pile's slope), which a granule's shape resists; its spheres are placed or filled on the host, so the "
        "builder can turn them into clumps"),
}
"""The mechanisms an effect may need (:attr:`warpdem.calibration.gap.effects.base.Effect.needs`) and a scene
may offer (:attr:`Diagnosis.mechanisms`): name → meaning and the check on the built scene's outputs. An effect
that needs nothing (cohesion, air drag) acts on the granules of every scene."""


@dataclass(frozen=True)
class MeasurementCV:
    """The relative measurement SD of one kind of observable, where the data give none."""

    cv: float
    """Relative SD of one measurement (a fraction)."""
    dof: float
    """Degrees of freedom of the estimate (inf: an assumption, taken as known)."""
    source: str


@dataclass(frozen=True)
class Observable:
    """A result of a scene that measured data can name."""

    name: str
    unit: str
    """The unit the scene reports it in ('' = dimensionless, written ``-`` in a CSV)."""
    description: str
    count: int | str | None = None
    """A vector result: entries ``name[1]`` … ``name[count]``, count a number or the scene parameter giving it."""
    stage: str | None = None
    """The path stage it measures (one of :data:`PATH_STAGES`; None: none, 'other' in a report)."""
    bounds: tuple | None = None
    """(lo, hi, what): the values a measurement of it can have at all (a value outside is refused when a file
    is read); None: unbounded, except that a mass [g] or mass flow [g/s] is never negative."""
    measurement_cv: MeasurementCV | None = None
    """The measurement CV the study's own replicate spreads give it (None: the stated default)."""
    derive: Callable | None = None
    """For a result the scene does not report itself: ``derive(params, result)`` → its value from one world's
    resolved ``params`` and ``result`` (name → Measurement), or None / [] where it cannot be had."""
    only_with: str = ""
    """Where the scene reports it only under a condition (the effect that adds its gate), that condition in
    words; empty: every run reports it."""

    def label(self) -> str:
        """The name as a CSV writes it: ``name[k]`` for a vector."""
        return f"{self.name}[k]" if self.count is not None else self.name


NON_NEGATIVE = math.inf
"""The upper end of a bound that only excludes negative values (``bounds=(0.0, NON_NEGATIVE, "a time")``)."""


@dataclass(frozen=True)
class ContactHypotheses:
    """The calibrated contact properties a scene's results depend on (the re-fits and shared factors the
    diagnosis tries), of the pairs it uses: fertilizer against each condition's ``material`` (or ``walls``),
    and fertilizer against itself where granules touch each other."""

    moves: dict
    """Property (restitution | sliding_friction | rolling_friction) → the scene's observables it moves, in the
    order tried (the separating measurement of an alias group)."""
    self_contact: bool = False
    """Granules touch each other: the fertilizer–fertilizer pair is a hypothesis too."""
    stiffness: tuple | None = None
    """The observables the scene's ``stiffness_scale`` moves (None: the scene has no stiffness scale)."""
    walls: tuple = ()
    """The wall materials its granules touch (empty: the ``material`` of each condition)."""

    @property
    def properties(self) -> tuple[str, ...]:
        return tuple(self.moves)


@dataclass(frozen=True)
class Setup:
    """A set-up value of a scene's test tried as the cause of a gap (:attr:`Diagnosis.setup`)."""

    parameter: str
    """The scene parameter."""
    mode: str
    """'factor' (× the condition's value), 'offset' (+, in the parameter's unit) or 'choice' (another reading)."""
    lo: float = 0.0
    hi: float = 0.0
    log: bool = False
    check_by: str = ""
    """The direct measurement that settles it (an alias group's separating measurement)."""
    moves: tuple = ()
    """Observables it moves."""


SETUP_MODES = ("factor", "offset", "choice")


@dataclass
class SelftestCase:
    """A scene's withheld-cause check (:mod:`warpdem.calibration.gap.selftest`): its conditions, the candidate
    and hidden causes, and the statistics' settings."""

    conditions: list
    heldout: list
    """Indices (from 0) of the held-out conditions."""
    effects: list
    """Candidate effects (each is also hidden in turn)."""
    parameters: list | None = None
    """Parameter candidates (keys; None: all the scene offers)."""
    hidden_parameters: list = field(default_factory=list)
    """Parameter keys hidden as errors (each a parameter case)."""
    hidden_setup: list = field(default_factory=list)
    """Set-up hypotheses (``setup.<parameter>``) hidden as errors of the test's set-up (each a set-up case);
    their candidates join the case's."""
    pairs: list = field(default_factory=list)
    """Pairs of effects hidden together."""
    magnitudes: int = 2
    redraws: int = 2
    null_redraws: int = 60
    seeds: int = 5
    replicates: int = 3
    noise_cv: float = 0.05
    grid_points: int = 4
    dt: float | None = None
    """Time step of the diagnosis [s] (the synthetic data use dt / 2); None: the scene's own (then the data
    use the scene's own too, and say so)."""
    observables: tuple | None = None
    bootstrap: int = 40
    lattice: float = 0.1
    """Fine-lattice step (coded units): coarser where a run is expensive, so redraws share more runs."""
    excluded: dict = field(default_factory=dict)
    """Effects the scene offers but the case leaves out, with why."""
    preset_conditions: dict = field(default_factory=dict)
    """Preset → (conditions, held-out indices) where a preset needs other conditions than :attr:`conditions`
    (a preset tuned for a different operating point measures nothing at the study's)."""
    scene: str = field(default="", kw_only=True)
    """The scene it checks (filled in from the scene that declares it)."""

    def at_preset(self, preset: str) -> "SelftestCase":
        """The case with the conditions of ``preset`` (:attr:`preset_conditions`), else itself."""
        if preset not in self.preset_conditions:
            return self
        conditions, heldout = self.preset_conditions[preset]
        return replace(self, conditions=conditions, heldout=heldout)


@dataclass(frozen=True)
class Diagnosis:
    """Everything the calibration and the gap diagnosis need of one scene (see the module docstring)."""

    observables: tuple[Observable, ...]
    contacts: ContactHypotheses
    setup: tuple[Setup, ...] = ()
    setup_missing: tuple[str, ...] = ()
    """Set-up quantities of the test the scene has no parameter for (not tried; the report lists them)."""
    test_setup: tuple[str, ...] = ()
    """Parameters of the test set-up (not of the device) that a real-data file should give; else the preset's."""
    selftest: SelftestCase | None = None
    mechanisms: frozenset = frozenset()
    """The :data:`MECHANISMS` the scene offers effects."""

    def observable(self, name: str) -> Observable | None:
        """The observable ``name`` (``name[k]`` allowed), or None."""
        base = name.split("[")[0]
        return next((o for o in self.observables if o.name == base), None)

    def problems(self, params) -> list[str]:
        """What is inconsistent in this declaration against the scene's :class:`~warpdem.scenes.params.ParamSet`
        ``params`` (empty when none): the registry tests and :func:`warpdem.calibration.gap.observables.
        declaration` report them."""
        out = []
        names = [o.name for o in self.observables]
        out += [f"observable {n!r} declared twice" for n in sorted({n for n in names if names.count(n) > 1})]
        for o in self.observables:
            if isinstance(o.count, str) and o.count not in params:
                out.append(f"observable {o.name!r}: count {o.count!r} is not a scene parameter")
            if o.stage is not None and o.stage not in PATH_STAGES:
                out.append(f"observable {o.name!r}: stage {o.stage!r} not in {PATH_STAGES}")
            if o.bounds is not None and not (len(o.bounds) == 3 and o.bounds[0] <= o.bounds[1]):
                out.append(f"observable {o.name!r}: bounds {o.bounds!r} are not (lo <= hi, what)")
        moved = [(f"contacts.moves[{p!r}]", obs) for p, obs in self.contacts.moves.items()]
        moved += [("contacts.stiffness", self.contacts.stiffness or ())]
        moved += [(f"setup {s.parameter!r}", s.moves) for s in self.setup]
        for where, obs in moved:
            out += [f"{where}: {o!r} is not an observable of the scene" for o in obs if o not in names]
        if self.contacts.stiffness is not None and "stiffness_scale" not in params:
            out.append("contacts.stiffness: the scene has no parameter stiffness_scale")
        for s in self.setup:
            if s.parameter not in params:
                out.append(f"setup {s.parameter!r}: not a scene parameter")
            if s.mode not in SETUP_MODES:
                out.append(f"setup {s.parameter!r}: mode {s.mode!r} not in {SETUP_MODES}")
        out += [f"test_setup {k!r}: not a scene parameter" for k in self.test_setup if k not in params]
        out += [f"mechanism {m!r}: not in MECHANISMS" for m in sorted(self.mechanisms) if m not in MECHANISMS]
        if self.selftest is not None:
            out += self._selftest_problems(params, names)
        return out

    def _selftest_problems(self, params, names) -> list[str]:
        case, out = self.selftest, []
        sets = [("conditions", case.conditions, case.heldout)]
        sets += [(f"preset_conditions[{p!r}]", c, h) for p, (c, h) in case.preset_conditions.items()]
        for where, conditions, heldout in sets:
            for c in conditions:
                out += [f"selftest {where}: {k!r} is not a scene parameter" for k in c
                        if k not in params and not k.startswith("pair.")]
            if not heldout or not all(0 <= h < len(conditions) for h in heldout) or len(heldout) >= len(conditions):
                out.append(f"selftest {where}: held-out {heldout} not a proper subset of 0 … {len(conditions) - 1}")
        out += [f"selftest observables: {o!r} is not an observable of the scene" for o in case.observables or ()
                if o not in names]
        setups = {f"setup.{s.parameter}" for s in self.setup}
        out += [f"selftest hidden_setup {k!r}: not a declared set-up hypothesis" for k in case.hidden_setup
                if k not in setups]
        out += [f"selftest pairs {p!r}: not both candidate effects" for p in case.pairs
                if not set(p) <= set(case.effects)]
        return out
