"""``warpdem gap``: sim-to-real gap diagnosis.

    warpdem gap diagnose --real DATA.csv --heldout 2 --effects cohesion,ground_bounce --preset small --out runs/gap
    warpdem gap diagnose --study --scene metering --preset paper --out runs/gap-table20  # the study's Table 20
    warpdem gap selftest --scene drop --preset tiny --json selftest.json    # or --scene all
    warpdem gap effects                                                     # the effect library and priors
    warpdem gap observables metering                                        # names and units for a CSV

``diagnose`` reads measurements (CSV format: warpdem.calibration.gap.data), simulates the scene of each
condition over seeds, ranks the candidates — unmodelled effects and re-fits of the model's own calibrated
parameters (warpdem.calibration.gap.parameters) — by held-out shrink, and writes report.md / report.json /
waterfall.png. ``--predict key=value ...`` adds a prediction (cell masses, CVFU or any result, mean and 90 %
interval over seeds) at that condition with the best effect, e.g. the study's operating optimum.
"""

from __future__ import annotations

import math
import shlex
import sys
import time
from pathlib import Path

import numpy as np

from warpdem.errors import ParameterError
from warpdem.io.provenance import provenance
from warpdem.scenes.params import did_you_mean
from warpdem.scenes.scene import SCENES

STUDY_OPTIMUM = {"working_length_mm": 31.0, "shaft_speed_rpm": 28.0, "flap_angle_deg": -1.0,
                 "inscribed_diameter_mm": 38.0, "grooves": 6, "lead_angle_deg": 65.0}
"""The study's operating optimum (L 31 mm, n 28 rpm, α −1°) on the centre wheel (D 38 mm, Z 6, θ 65°)."""


TABLE20_RUNTIME = ("at tiny about 540 worlds, 1-2 h on a 2-core\nCPU; at small, for a GPU (more than 9 min on "
                   "one H100). --workers N runs N processes at once.")
"""How long the README's Table 20 diagnosis takes (the README's Sim-to-real gap section)."""

DIAGNOSE_HELP = """Compare measured data with simulations of the scene that reproduces the test, locate
the gap and rank candidate effects by how far each closes it.

Every measured condition is simulated over --seeds seeds, unmodified and over each candidate's
prior (a coarse grid, then runs at the surrogate's minimum, all with the same seeds); each
candidate — an effect, or a re-fit of one of the model's calibrated parameters — is recalibrated
on the training conditions and judged on the --heldout ones (in-sample when none is held out)."""

DIAGNOSE_OUTPUTS = """writes into --out:
  report.md      the report: verdict, definitions, ledger, where the gap is, ranking, prediction
  report.json    the same content for scripts (warpdem.calibration.gap.report.rerender re-renders report.md)
  waterfall.png  bar chart of the rms gap without and with each effect (not with --no-plot)
  runs.sqlite    every finished batch of worlds (the store, unless --store names another): stopped (Ctrl-C,
                 a kill), the same command resumes and simulates only what is missing

how long: progress lines on stderr give each stage's worlds done of total and the time left.
Table 20 (--real calibration/gap/data/table20_soilbin_cells.csv: 1 condition, 5 seeds, all 14
candidates): """ + TABLE20_RUNTIME + """

real-data CSV format: python -m pydoc warpdem.calibration.gap.data
observable names and units of a scene: warpdem gap observables SCENE"""


SELFTEST_HELP = """Hide a cause in synthetic "real" data, diagnose it blind and report the rates (false alarms,
hidden effect named first, parameter error re-fitted, shrink) against their targets.

How long at tiny on a 2-core CPU (calibration/gap/reports/selftest_tiny.md): drop 500 s, incline 192 s, repose
86 min, metering 54 min with --workers 2; at small, run it on a GPU. --store FILE keeps every finished batch, so
the same command resumes after Ctrl-C or a kill."""


def register(parser) -> None:
    import argparse

    sub = parser.add_subparsers(dest="gap_command", required=True)
    d = sub.add_parser("diagnose", help="ledger, localisation and ranking of effects against measured data",
                       description=DIAGNOSE_HELP, epilog=DIAGNOSE_OUTPUTS,
                       formatter_class=argparse.RawDescriptionHelpFormatter)
    d.add_argument("--real", action="append", default=[], metavar="CSV", help="measured data CSV (repeatable)")
    d.add_argument("--study", action="store_true",
                   help="use the study's shipped measurements (three scenes: give --scene)")
    d.add_argument("--scene", default=None,
                   help="diagnose this scene only (default: the data's scene, when they hold one)")
    d.add_argument("--preset", default="small", help="tiny | small | paper (default: %(default)s)")
    d.add_argument("--seeds", type=int, default=5, help="simulation seeds per condition, >= 5 (default: %(default)s)")
    d.add_argument("--heldout", default="", metavar="N[,N...]",
                   help="condition numbers held out to judge the effects (from 1, in file order; default: none, "
                        "the shrink is then in-sample)")
    d.add_argument("--effects", default="", metavar="NAME[,NAME...]",
                   help="candidate effects (default: all the scene offers; list: warpdem gap effects)")
    d.add_argument("--parameters", default=None, metavar="KEY[,KEY...]",
                   help="calibrated parameters to try as re-fits (default: all the scene offers at the data's "
                        "conditions, e.g. pair.fertilizer.PA.restitution; 'none': effects only)")
    d.add_argument("--measurement-cv", default=None, metavar="PCT|none",
                   help="measurement CV [%%] of the rows without a spread of their own (default: the data's own "
                        "replicates of that observable, else the CV its scene declares for the observable, "
                        "else 10 %%); 'none': no CV, such a row is not "
                        "testable against an exact simulation")
    d.add_argument("--grid", type=int, default=4,
                   help="prior grid points per one-parameter effect (two-parameter: at least 7; default: %(default)s)")
    d.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                   help="scene parameter for every run, over the preset and the conditions (repeatable)")
    d.add_argument("--predict", nargs="*", default=None, metavar="KEY=VALUE",
                   help="also predict this condition with the accepted effect; no value or 'optimum': the study's "
                        "operating optimum")
    d.add_argument("--device", default=None, help="Warp device, e.g. cpu or cuda:0 (default: Warp's default)")
    d.add_argument("--out", default="gap-report", metavar="DIR",
                   help="output folder for report.md, report.json, waterfall.png (default: %(default)s)")
    d.add_argument("--no-plot", action="store_true", help="do not draw waterfall.png (no matplotlib needed)")
    _store_arguments(d, f"OUT/{DEFAULT_STORE}, so the same command resumes",
                     f"{DEFAULT_CHUNK_WORLDS['cpu']} on the CPU, {DEFAULT_CHUNK_WORLDS['cuda']} on CUDA: every run "
                     "has one time step, so the chunks do not change a result")
    s = sub.add_parser("selftest", help="withheld-cause check on synthetic data (nulls, effects, parameter errors)",
                       description=SELFTEST_HELP)
    s.add_argument("--scene", default="drop", help=" | ".join(SCENES) + " | all: a scene whose declaration has a selftest "
                   "case (default: %(default)s)")
    s.add_argument("--preset", default="tiny", help="tiny | small | paper (default: %(default)s)")
    s.add_argument("--json", required=True, help="output JSON path")
    s.add_argument("--markdown", default=None, metavar="PATH", help="also write a markdown summary here")
    s.add_argument("--device", default=None, help="Warp device, e.g. cpu or cuda:0 (default: Warp's default)")
    s.add_argument("--seed", type=int, default=2026, help="seed of the hidden magnitudes (default: %(default)s)")
    s.add_argument("--effects", default=None, metavar="NAME[,NAME...]|all",
                   help="candidate (and hidden) effects instead of the case's own; 'all': every effect the scene "
                        "offers (list: warpdem gap effects)")
    _store_arguments(s)
    sub.add_parser("effects", help="list the effect library: parameters, units and prior ranges")
    o = sub.add_parser("observables", help="the observables (names, units) a scene reports, for a real-data CSV")
    o.add_argument("scene", help="drop | incline | repose | metering")


DEFAULT_CHUNK_WORLDS = {"cpu": 60, "cuda": 240}
"""``gap diagnose``'s worlds per batched build without --chunk-worlds: a stop loses at most one chunk."""


def _store_arguments(p, default: str = "none", default_chunk: str = "all of a stage at once") -> None:
    p.add_argument("--store", default=None, metavar="FILE",
                   help="SQLite file keeping every finished batch of runs: the same command started again with it "
                        f"(after Ctrl-C, a wall-time limit or a kill) simulates only what it had not finished "
                        f"(default: {default})")
    p.add_argument("--chunk-worlds", type=int, default=None, metavar="N",
                   help=f"at most N worlds per batched build (default: {default_chunk}); with a store, what a "
                        "stop loses is at most one chunk")
    p.add_argument("--workers", type=int, default=1, metavar="N",
                   help="simulate in N processes at once (default 1): on the CPU one core each (a Warp CPU kernel "
                        "uses one thread), on CUDA one GPU each")


def _check_chunk(args) -> None:
    from warpdem.calibration.gap.attribution import worker_processes

    if args.chunk_worlds is not None and args.chunk_worlds < 1:
        raise ParameterError("--chunk-worlds", args.chunk_worlds, "an integer >= 1 (worlds per batched build)")
    worker_processes(args.device, args.workers)  # a bad --workers fails before any run


DEFAULT_STORE = "runs.sqlite"
"""``gap diagnose`` keeps its finished batches in ``--out``/this file unless ``--store`` names another."""


def _open_store(args, path=None):
    """The CampaignStore of ``path`` (default ``--store``; None without either)."""
    path = args.store if path is None else path
    if path is None:
        return None
    from warpdem.calibration.store import CampaignStore

    return CampaignStore(path)


def _check_real_path(path) -> None:
    """``--real PATH`` names a file: a folder is refused with the CSV files it holds as the suggestion."""
    from pathlib import Path

    p = Path(path)
    if p.is_dir():
        csvs = sorted(q.name for q in p.glob("*.csv"))
        hint = ("did you mean " + " or ".join(repr(str(p / c)) for c in csvs[:3]) + "?") if csvs else ""
        raise ParameterError("--real", str(path), "a measured-data CSV file, not a folder", hint)
    if not p.is_file():
        hint = did_you_mean(p.name, [q.name for q in p.parent.glob("*.csv")]) if p.parent.is_dir() else ""
        raise ParameterError("--real", str(path), "an existing measured-data CSV file (not found)", hint)


def _parse_sets(items, flag: str = "--set") -> dict:
    from warpdem.scenes.params import parse_assignment
    from warpdem.calibration.gap.data import _coerce

    return {k: _coerce(v) for k, v in (parse_assignment(t, flag) for t in items)}


def predict(scene, preset, condition: dict, seeds, effect_setting, device=None, overrides=None) -> dict:
    """Mean and 5–95 % spread over seeds of the compared results at ``condition`` (with ``effect_setting``).

    A seed whose value is undefined (e.g. CVFU with an empty cell) is left out of that quantity and counted."""
    from warpdem.calibration.gap import runner  # looked up at call time: one simulate, wherever it is replaced

    res = runner.simulate(scene, preset, [condition], seeds, [effect_setting], device, overrides)[0][0]
    names = sorted({n for r in res for n in r}, key=lambda n: (n.split("[")[0], len(n), n))
    out = []
    for n in names:
        v = np.array([r[n][0] for r in res if n in r], float)
        unit = next(r[n][1] for r in res if n in r)
        ok = v[np.isfinite(v)]
        out.append({"name": n, "unit": unit, "mean": float(ok.mean()) if ok.size else float("nan"),
                    "lo": float(np.percentile(ok, 5)) if ok.size else float("nan"),
                    "hi": float(np.percentile(ok, 95)) if ok.size else float("nan"),
                    "seeds": int(ok.size)})
    model = "no candidate effect applied (none was accepted)" if not effect_setting else "with " + ", ".join(
        f"{e} ({', '.join(f'{k}={x:.3g}' for k, x in vals.items())})" for e, vals in effect_setting.items())
    return {"condition": ", ".join(f"{k}={v}" for k, v in condition.items()), "model": model,
            "seeds": len(seeds), "quantities": out}


def run_settings(scene, preset: str, overrides: dict | None) -> dict:
    """What the runs changed from the scene's defaults: the preset's overrides and the ``--set`` values."""
    defaults = scene.params.defaults() if callable(scene.params.defaults) else dict(scene.params.defaults)
    return {"preset_overrides": {k: {"value": v, "default": defaults.get(k)} for k, v in scene.presets[preset].items()
                                 if defaults.get(k, object()) != v},
            "set": dict(overrides or {})}


def run(args) -> int:
    if args.gap_command == "effects":
        from warpdem.calibration.gap.effects import EFFECTS

        for e in EFFECTS.values():
            print(f"{e.name:18s} {e.title}; scenes: {', '.join(e.scenes)}")
            print(f"{'':18s}   {e.description}")
            for p in e.params:
                print(f"{'':18s}   {p.name} in [{p.lo:g}, {p.hi:g}] {p.unit}: {p.help}")
        return 0
    if args.gap_command == "observables":
        from warpdem.calibration.gap.observables import describe

        lines = describe(args.scene)
        print(f"Observables of scene {args.scene!r} (a real-data CSV names these, in these units; '-': no unit):")
        print("\n".join(lines))
        return 0
    if args.gap_command == "selftest":
        from warpdem.calibration.gap.selftest import cases, markdown, run_selftest, with_effects, write_json

        known = cases()
        scenes = list(known) if args.scene == "all" else [args.scene]
        for name in scenes:
            if name not in known:
                raise ParameterError("--scene", name, " | ".join(known) + " | all", did_you_mean(name, known))
        from warpdem.io.run_folder import check_output_file

        _check_chunk(args)
        check_output_file(args.json, "--json", create=False)  # before the runs, not after them
        if args.markdown:
            check_output_file(args.markdown, "--markdown", create=False)
        effects = None if args.effects is None else (
            "all" if args.effects.strip() == "all" else [e.strip() for e in args.effects.split(",") if e.strip()])
        # every scene's case is set up before any run, so a misspelt effect fails first
        configs = {name: known[name] if effects is None else with_effects(known[name], effects) for name in scenes}
        store = _open_store(args)
        results = {name: run_selftest(name, args.preset, args.device, args.seed,
                                      progress=lambda m: print(m, file=sys.stderr), config=configs[name],
                                      store=store, chunk_worlds=args.chunk_worlds, workers=args.workers)
                   for name in scenes}
        for r in results.values():
            r.update(provenance(getattr(args, "command_line", None)))
        check_output_file(args.json, "--json")
        write_json(results if len(scenes) > 1 else results[scenes[0]], args.json)
        if args.markdown:
            check_output_file(args.markdown, "--markdown")
            with open(args.markdown, "w") as f:
                f.write(markdown(results))
        for name, r in results.items():
            print(selftest_summary(name, r))
        print(f"wrote {args.json}" + (f" and {args.markdown}" if args.markdown else ""))
        return 0
    return _diagnose(args)


RATES = {
    "ledger_false_alarm_rate": "ledger false alarms (null data flagged as a gap)",
    "attribution_false_alarm_rate": "attribution false alarms (null data 'explained')",
    "top1_rate": "hidden effect named first",
    "group_rate": "hidden effect in the chosen alias group",
    "parameter_rate": "parameter error found by a re-fit",
    "setup_rate": "set-up error found as a set-up value",
    "two_effects_one_named_rate": "two hidden effects: one of them named",
    "mean_shrink": "mean held-out shrink R",
}
"""The selftest's rates in words, in the order its summary lists them (the targets are the selftest's own
``TARGETS``, reported per rate in its result's ``targets``)."""


def selftest_summary(scene: str, result: dict) -> str:
    """A selftest result as a readable table: each rate, its value, its target and whether it is met, then how
    many targets were met and over how many cases each rate was measured."""
    targets = result.get("targets", {})
    lines = [f"selftest {scene} (preset {result.get('preset')}, {result.get('device')}): "
             f"{result.get('null_redraws', 0)} null redraws, {result.get('detectable_effect_cases', 0)} detectable "
             f"effect cases, {result.get('detectable_parameter_cases', 0)} detectable parameter cases, "
             f"{result.get('wall_time_s', 0.0):.0f} s"]
    width = max(len(v) for v in RATES.values())
    for key, words in RATES.items():
        value = result.get(key)
        t = targets.get(key, {})
        met = t.get("met")
        verdict = "" if not t else ("not measurable here" if met is None else "met" if met else "NOT met")
        shown = "–" if value is None else f"{value:.2f}"
        lines.append(f"  {words:{width}s}  {shown:>5s}  {('target ' + t['target']) if t else '':14s}  "
                     f"{verdict}".rstrip())
    judged = [k for k, t in targets.items() if t.get("met") is not None]
    missed = [k for k in judged if not targets[k]["met"]]
    lines.append(f"  {len(judged) - len(missed)} of {len(judged)} measurable targets met"
                 + (": not met " + ", ".join(RATES.get(k, k) for k in missed) if missed else "")
                 + (f"; {len(targets) - len(judged)} not measurable (no detectable case)" if len(judged) < len(targets)
                    else ""))
    return "\n".join(lines)


def command_line(args) -> str:
    """The ``warpdem gap diagnose`` command line of ``args`` (the report shows it, to rerun the diagnosis)."""
    words = ["warpdem", "gap", "diagnose"] + (["--study"] if args.study else [])
    words += [w for path in args.real for w in ("--real", path)]
    for flag, value in (("--scene", args.scene), ("--preset", args.preset), ("--seeds", args.seeds),
                        ("--heldout", args.heldout), ("--effects", args.effects),
                        ("--parameters", args.parameters), ("--measurement-cv", args.measurement_cv),
                        ("--grid", args.grid),
                        ("--device", args.device), ("--store", args.store),
                        ("--chunk-worlds", args.chunk_worlds),
                        ("--workers", None if args.workers == 1 else args.workers)):
        if value not in (None, ""):
            words += [flag, str(value)]
    words += [w for item in args.set for w in ("--set", item)]
    words += ["--predict", *args.predict] if args.predict is not None else []
    words += ["--out", args.out] + (["--no-plot"] if args.no_plot else [])
    return shlex.join(words)


def parse_measurement_cv(text):
    """``--measurement-cv``: None (the default rule), "none", or a CV in per cent → a fraction."""
    if text is None or text.strip().lower() == "none":
        return None if text is None else "none"
    try:
        value = float(text)
    except ValueError:
        value = math.nan
    if not 0.0 < value < 100.0:
        raise ParameterError("--measurement-cv", text, "a CV in per cent in (0, 100), or 'none'")
    return value / 100.0


def parse_heldout(text: str, count: int) -> list[int]:
    """``--heldout`` "2,3" as 0-based condition indices (numbers from 1, in file order), at least one left to train."""
    try:
        numbers = [int(x) for x in text.split(",") if x.strip()]
    except ValueError:
        raise ParameterError("--heldout", text, f"comma-separated condition numbers in [1, {count}]") from None
    for n in numbers:
        if not 1 <= n <= count:
            raise ParameterError("--heldout", n, f"condition numbers in [1, {count}] (the data's conditions, in "
                                 "file order)")
    if len(set(numbers)) >= count:
        raise ParameterError("--heldout", text, f"at most {count - 1} of the {count} conditions (one must remain "
                             "to recalibrate the effects)")
    return [n - 1 for n in numbers]


MIN_GRID, MAX_GRID = 3, 50  # --grid: prior points along one parameter (a quadratic needs 3; 50 is a campaign)


def _diagnose(args) -> int:
    """``warpdem gap diagnose``: every input checked before anything is written, then the runs (resumable from
    the store), then the report."""
    from warpdem.calibration.gap.parameters import catalogue
    from warpdem.calibration.gap.runner import with_one_time_step

    _check_chunk(args)
    cv = parse_measurement_cv(args.measurement_cv)
    if args.seeds < 5:
        raise ParameterError("--seeds", args.seeds, "an integer >= 5 (the ledger needs a seed spread)")
    if not MIN_GRID <= args.grid <= MAX_GRID:
        raise ParameterError("--grid", args.grid, f"an integer in [{MIN_GRID}, {MAX_GRID}] (a candidate's quadratic "
                             f"response surface needs {MIN_GRID} points along each parameter)")
    real = _read_real_data(args)
    scene = _data_scene(args, real)
    conditions = [c for s, c in real.conditions() if s == scene.name]
    heldout = parse_heldout(args.heldout, len(conditions))
    effects = _chosen_effects(args.effects, scene.name)
    overrides = _parse_sets(args.set) or None
    parameters = None
    if args.parameters is not None:
        parameters = [] if args.parameters.strip() == "none" else [p.strip() for p in args.parameters.split(",")
                                                                   if p.strip()]
    cat = catalogue(scene, args.preset, conditions, effects, parameters, overrides)  # a bad key fails before runs
    overrides = with_one_time_step(scene, args.preset, conditions, cat, overrides,
                                   lambda m: print(m, file=sys.stderr))
    target = None
    if args.predict is not None:
        target = dict(STUDY_OPTIMUM) if args.predict in ([], ["optimum"]) else _parse_sets(args.predict, "--predict")
        scene.resolve({**target, **(overrides or {})}, preset=args.preset)  # a bad key fails before the runs
    t0 = time.perf_counter()
    ran = _run_stored(args, scene, conditions, real, heldout, effects, parameters, overrides, cv)
    if ran is None:
        return 130
    diag, raw = ran
    prediction = None
    if target is not None:
        best = next((c for c in diag.candidates if c.name == diag.best), None)
        setting = {best.name: best.best} if best else None
        prediction = predict(scene, args.preset, target, list(range(args.seeds)), setting, args.device, overrides)
    path = _write_diagnosis(args, scene, conditions, real, heldout, effects, overrides, diag, raw, prediction,
                            time.perf_counter() - t0)
    print(f"{diag.verdict}; report: {path}")
    return 0


def _read_real_data(args):
    """The measured data of ``--real`` (and ``--study``), merged; a missing or malformed file fails here."""
    from warpdem.calibration.gap.data import load_real_data, study_data

    if not args.real and not args.study:
        raise ParameterError("--real", "none", "a measured data CSV (or --study for the study's data)")
    real = study_data() if args.study else None
    for path in args.real:
        _check_real_path(path)
        d = load_real_data(path)
        real = d if real is None else real.merge(d)
    return real


def _data_scene(args, real):
    """The scene to diagnose: ``--scene``, or the data's only one; its ``--preset`` checked."""
    from warpdem.scenes.scene import get_scene

    scenes = real.scenes()
    scene_name = args.scene or (scenes[0] if len(scenes) == 1 else None)
    if scene_name is None:
        raise ParameterError("--scene", "none", "one of the data's scenes: " + ", ".join(scenes))
    if scene_name not in scenes:
        raise ParameterError("--scene", scene_name, "one of the data's scenes: " + ", ".join(scenes),
                             did_you_mean(scene_name, scenes))
    scene = get_scene(scene_name)
    if args.preset not in scene.presets:
        raise ParameterError("--preset", args.preset, " | ".join(scene.presets),
                             did_you_mean(args.preset, scene.presets))
    return scene


def _chosen_effects(text: str, scene_name: str) -> list[str]:
    """``--effects`` (comma-separated; empty: every effect the scene supports), each one the scene supports."""
    from warpdem.calibration.gap.effects import effects_for_scene

    offered = effects_for_scene(scene_name)
    effects = [e.strip() for e in text.split(",") if e.strip()] or offered
    for e in effects:
        if e not in offered:
            raise ParameterError("--effects", e, f"effects of scene {scene_name!r}: " + ", ".join(offered),
                                 did_you_mean(e, offered))
    return effects


def _chunk_worlds(args) -> int:
    """--chunk-worlds, else :data:`DEFAULT_CHUNK_WORLDS` for the device."""
    if args.chunk_worlds is not None:
        return args.chunk_worlds
    from warpdem.engine.builder import resolve_device

    return DEFAULT_CHUNK_WORLDS["cuda" if resolve_device(args.device).is_cuda else "cpu"]


def _run_stored(args, scene, conditions, real, heldout, effects, parameters, overrides, cv):
    """The diagnosis' runs through the store (``--store``, else ``--out``/runs.sqlite): (Diagnosis, raw), or None
    when interrupted (what finished is kept; the same command resumes). Only now is anything written."""
    from warpdem.calibration.gap.attribution import Runner, run_diagnosis
    from warpdem.io.run_folder import check_output_dir, check_output_file

    store_path = Path(args.store) if args.store is not None else Path(args.out) / DEFAULT_STORE
    check_output_dir(args.out, "--out", create=False)
    check_output_file(store_path, "--store", create=False)
    check_output_dir(args.out, "--out")
    store = _open_store(args, store_path)
    say = lambda m: print(m, file=sys.stderr)  # noqa: E731
    runner = None
    try:
        with Runner(scene, args.preset, conditions, list(range(args.seeds)), args.device, overrides, store,
                    _chunk_worlds(args), say, args.workers) as runner:
            if runner.loaded:
                say(f"gap diagnose: {runner.loaded} worlds read back from the store {store_path} (a run of the same "
                    "conditions, seeds and settings); delete it to simulate afresh")
            return run_diagnosis(scene, args.preset, conditions, real, heldout, effects, list(range(args.seeds)),
                                 args.grid, args.device, overrides, parameters=parameters, runner=runner, cv=cv)
    except KeyboardInterrupt:
        kept = (runner.runs + runner.loaded) if runner is not None else 0
        lost = f" (of the chunk that was running, at most {_chunk_worlds(args)} worlds, nothing is kept)"
        say(f"\ngap diagnose: interrupted; {kept} finished worlds are kept in {store_path}{lost}. The same command "
            "resumes, simulating only the rest:\n" + shlex.join(["warpdem", *getattr(args, "argv", sys.argv[1:])]))
        return None


def _write_diagnosis(args, scene, conditions, real, heldout, effects, overrides, diag, raw, prediction,
                     wall_time_s: float) -> Path:
    """report.md / report.json / waterfall.png of the diagnosis into ``--out``; returns the report's path."""
    from warpdem.calibration.gap.path import path_section
    from warpdem.calibration.gap.report import summary, write_report

    content = {**summary(diag, conditions, prediction, raw["catalogue"]), **provenance(command_line(args))}
    content["path"] = path_section(scene.name, args.preset, conditions, raw["runner"].results([None])[0], real,
                                   overrides)
    content["settings"] = {**run_settings(scene, args.preset, overrides), "seeds": args.seeds, "grid": args.grid,
                           "effects": effects, "parameters": [n for n in raw["catalogue"] if n not in effects],
                           "heldout": [h + 1 for h in heldout], "measurement_cv": args.measurement_cv,
                           "device": str(args.device or "default"),
                           "worlds_simulated": raw["runner"].runs,
                           "worlds_read_from_store": raw["runner"].loaded,
                           "wall_time_s": wall_time_s}
    return write_report(content, args.out, scene.name, args.preset, real.source, plot=not args.no_plot)
