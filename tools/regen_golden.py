"""Regenerate the golden traces in tests/golden/ (the only tool that rewrites them).

Each golden is a bench config ``tests/golden/NAME.toml`` next to its trace ``NAME.csv`` and
``NAME.units.json``. This tool reruns the bench on each config and replaces the trace, printing
what changed against the old golden: per signal its worst deviation (where and when) and whether
that exceeds the regression tolerance (tests/golden/tolerances.toml), or "new"::

    python tools/regen_golden.py                   # every golden
    python tools/regen_golden.py step_steer_mpc    # some (names, or NAME.toml paths)
    python tools/regen_golden.py --check           # only report what would change (exit 1 if any)
    python tools/regen_golden.py -j 2              # two bench runs in parallel

A new golden: write its ``NAME.toml`` (``run.scenario``, ``run.duration_s``,
``run.record_period_s = 0.02``, ``cueing.algorithm``...) and run this tool with NAME, or let the
tool write the config from ``--set`` overrides (``run.record_period_s = 0.02`` unless given)::

    python tools/regen_golden.py --new step_steer_washout --set run.scenario=step_steer \
        --set cueing.algorithm=washout --set run.duration_s=3

A run that does not complete writes nothing (exit 2).
"""

from __future__ import annotations

import argparse
import shutil
import sys
import tempfile
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

from hil.errors import ConfigError, HilError

GOLDEN_DIR = Path(__file__).resolve().parents[1] / "tests" / "golden"
TOLERANCES = GOLDEN_DIR / "tolerances.toml"
#: A golden CSV larger than this wants a shorter run or a longer record period.
MAX_BYTES = 200_000


def golden_configs(names: list[str] | None = None, golden_dir: Path = GOLDEN_DIR) -> list[Path]:
    """The golden configs: every ``NAME.toml`` but tolerances.toml, or the named ones."""
    if not names:
        return sorted(p for p in golden_dir.glob("*.toml") if p.name != TOLERANCES.name)
    out = []
    for n in names:
        p = Path(n) if n.endswith(".toml") else golden_dir / f"{n}.toml"
        if not p.is_file():
            known = ", ".join(q.stem for q in golden_configs(None, golden_dir))
            raise ConfigError(f"no such golden config; known: {known}", file=str(p))
        out.append(p)
    return out


def new_config(name: str, sets: list[str], golden_dir: Path = GOLDEN_DIR) -> Path:
    """Write ``golden_dir/NAME.toml`` from ``--set`` overrides (validated first); refuse to overwrite."""
    import tomli_w

    from hil.config.bench import apply_sets, load_bench_config

    path = golden_dir / f"{name}.toml"
    if path.exists():
        raise ConfigError("exists already; edit it or choose another name", file=str(path))
    data = apply_sets({"run": {"record_period_s": 0.02}}, sets)
    text = (f"# Golden trace config {name} (written by tools/regen_golden.py --new). Every key not\n"
            f"# given takes its code default (hil/config/bench.py and the algorithm modules, not configs/default.toml); only tools/regen_golden.py rewrites {name}.csv.\n\n"
            + tomli_w.dumps(data))
    path.write_text(text)
    try:
        load_bench_config(path)
    except Exception:
        path.unlink()
        raise
    return path


def run_golden(config: Path, out_dir: Path) -> tuple[Path, dict]:
    """Run the bench on a golden config into ``out_dir`` (created); return (trace.csv, summary)."""
    from hil.bench.bench import run_bench
    from hil.config.bench import load_bench_config

    run_dir, summary = run_bench(load_bench_config(config), out_dir)
    return run_dir / "trace.csv", summary


def describe_change(new_trace: Path, old_csv: Path) -> tuple[bool, list[str]]:
    """(changed, lines): how the new trace differs from the old golden, per signal."""
    from hil.analysis.regress import RegressError, compare_traces, load_tolerances

    if not old_csv.is_file():
        return True, ["new"]
    tol = load_tolerances(TOLERANCES if TOLERANCES.is_file() else None)
    try:
        exact = compare_traces(new_trace, old_csv, tol.with_overrides(atol=0.0, rtol=0.0))
        loose = compare_traces(new_trace, old_csv, tol)
    except RegressError as exc:
        return True, [f"not comparable with the old golden: {exc}"]
    if exact.passed:
        return False, ["unchanged"]
    failing = {f.name for f in loose.failures}
    lines = [f"{len(exact.failures)} of {len(exact.compared)} signals changed, "
             f"{len(failing)} beyond the regression tolerance:"]
    for f in sorted(exact.failures, key=lambda f: (f.name not in failing, f.name)):
        mark = "FAILS" if f.name in failing else "within tolerance"
        lines.append(f"  {f.name:<30} worst {f.worst_deviation:.4g} {f.unit} at t={f.time_s:.4g} s "
                     f"(index {f.index}, golden {f.golden_value:.6g}, now {f.value:.6g})  {mark}")
    return True, lines


def regen_one(config: Path, check: bool = False) -> tuple[str, bool, list[str], int]:
    """Regenerate one golden; returns (name, changed, report lines, exit code)."""
    name = config.stem
    old_csv = config.with_suffix(".csv")
    with tempfile.TemporaryDirectory(prefix=f"golden_{name}_") as tmp:
        trace, summary = run_golden(config, Path(tmp) / "run")
        if summary.get("status") != "completed":
            return name, False, [f"run {summary.get('status')}: {summary.get('reason')}; golden not written"], 2
        changed, lines = describe_change(trace, old_csv)
        size = trace.stat().st_size
        if size > MAX_BYTES:
            lines.append(f"warning: {size / 1e3:.0f} kB > {MAX_BYTES / 1e3:.0f} kB: shorten run.duration_s "
                         f"or raise run.record_period_s in {config.name}")
        if changed and not check:
            shutil.copyfile(trace, old_csv)
            shutil.copyfile(trace.with_name("trace.units.json"), config.with_suffix(".units.json"))
            lines.append(f"wrote {old_csv.name} ({size / 1e3:.0f} kB, {summary.get('sim_time_s', 0):.2f} s "
                         f"simulated in {summary.get('wall_time_s', 0):.2f} s)")
    return name, changed, lines, 0


def main(argv: list[str] | None = None) -> int:

    try:
        return _main(argv)
    except HilError as exc:
        print(f"regen_golden: error: {exc}", file=sys.stderr)
        return 2


def _main(argv: list[str] | None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("names", nargs="*", help="golden names (default: all in tests/golden/)")
    ap.add_argument("--check", action="store_true", help="report what would change, write nothing; "
                    "exit 1 if anything changed")
    ap.add_argument("-j", "--jobs", type=int, default=1, help="bench runs in parallel (processes)")
    ap.add_argument("--new", metavar="NAME", help="write tests/golden/NAME.toml from the --set overrides, "
                    "then make its golden")
    ap.add_argument("--set", dest="sets", action="append", default=[], metavar="KEY=VALUE",
                    help="with --new: a config key, e.g. --set run.scenario=step_steer")
    args = ap.parse_args(argv)
    if args.sets and not args.new:
        ap.error("--set goes with --new NAME")
    if args.new:
        print(f"wrote {new_config(args.new, args.sets)}")
        args.names = [*args.names, args.new]
    configs = golden_configs(args.names)
    if args.jobs > 1:
        with ProcessPoolExecutor(args.jobs) as pool:
            results = list(pool.map(regen_one, configs, [args.check] * len(configs)))
    else:
        results = [regen_one(c, args.check) for c in configs]
    rc = 0
    for name, changed, lines, code in results:
        print(f"{name}: {lines[0]}")
        for line in lines[1:]:
            print(f"  {line}" if not line.startswith("  ") else line)
        rc = max(rc, code, 1 if (args.check and changed) else 0)
    n_changed = sum(1 for r in results if r[1])
    print(f"{len(results)} goldens, {n_changed} {'would change' if args.check else 'changed'}")
    return rc


if __name__ == "__main__":
    sys.exit(main())
