"""``hil check-fmu FILE --role vehicle|platform [--config CONFIG] [--variant legs|pose]``.

Says whether an FMU can fill a role (:mod:`hil.signals`) and, if not, exactly what is wrong, one
line per problem naming the variable:

1. ``fmpy.validation.validate_fmu`` (model description schema and consistency);
2. FMI 2.0 or 3.0, a Co-Simulation interface ("Model Exchange only" otherwise);
3. a binary for this machine (else the platforms it has);
4. every role signal after the config's mapping: present, causality, type, unit convertible,
   a value of its own (no two role signals on one value reference and type);
5. a smoke co-simulation: 0.5 s at 1 ms with neutral inputs (platform legs at neutral, pose 0,
   vehicle pedals and steering 0); every role output must stay finite.

Exit 0: the FMU can be used; 1: it cannot; 2: usage error, unreadable file (an fmiVersion other
than 2.0/3.0 or a structure of the other version included), or a config error (a ``parameters``
entry the FMU refuses or the bench sets itself from the platform file or the scenario).
"""

from __future__ import annotations

import argparse
import math
import sys
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Mapping

from hil.errors import ConfigError, FmuError, HilError, one_line
from hil.signals import ACTUATOR, LEG_FORCE, SATURATED

__all__ = ["Problem", "check_fmu", "main"]


@dataclass(frozen=True)
class Problem:
    """One finding: ``severity`` "error" (the FMU cannot be used) or "note" (derived, filled).

    ``incompatible`` marks errors of the file itself (not FMI 2/3, Model Exchange only, no binary for
    this machine): bad input, exit code 2, as opposed to a role signal that does not fit (exit 1).
    """

    severity: str
    message: str
    variable: str | None = None
    incompatible: bool = False

    def __str__(self) -> str:
        return f"{self.severity}: {self.message}"


def _binary_problem(path: Path, md) -> Problem | None:
    import fmpy

    have = fmpy.supported_platforms(str(path))
    # fmpy names the platforms FMI 2 style (linux64) for FMI 3 FMUs too (x86_64-linux folder)
    here = fmpy.platform + (f" / {fmpy.platform_tuple}" if md.fmiVersion == "3.0" else "")
    if fmpy.platform in have:
        return None
    binaries = [p for p in have if p not in ("c-code",)]
    srcs = " (it has C sources: rebuild them for this machine, e.g. fmpy.util.compile_platform_binary)" \
        if "c-code" in have else ""
    return Problem("error", f"no binary for this machine ({here}); the FMU has binaries for: "
                            f"{', '.join(binaries) if binaries else 'none'}{srcs}", incompatible=True)


def check_fmu(path: str | Path, role: str, mapping: Mapping[str, Any] | None = None, variant: str = "legs", *,
              parameters: Mapping[str, Any] | None = None, platform_cfg=None, smoke_s: float = 0.5,
              dt_s: float = 1e-3, file: str | None = None) -> list[Problem]:
    """Check that the FMU at ``path`` can fill ``role``; the problems found (empty: usable).

    Parameters
    ----------
    path : path
    role : {"vehicle", "platform"}
    mapping : dict, optional
        The config's ``[role.mapping]`` table.
    variant : {"legs", "pose"}
    parameters : dict, optional
        FMU parameters for the smoke run.
    platform_cfg : PlatformConfig, optional
        Geometry (default: the shipped one).
    smoke_s, dt_s : float
        Smoke co-simulation length and step, s.

    Returns
    -------
    list of Problem
        Errors (one per problem, naming the variable) and notes (what will be derived).

    Raises
    ------
    FmuError
        The file is missing or not a readable FMU.
    ConfigError
        A malformed mapping; a parameter the config sets that the FMU refuses, or that the bench
        sets itself from the platform file; a platform-file value the FMU refuses.
    """
    from fmpy.validation import validate_fmu

    from hil.fmi.mapping import (VEHICLE_BENCH_PARAMETERS, bind_role, check_bench_parameters, declared_units,
                                 open_role_slave, parse_mapping)
    from hil.fmi.slave import read_model_description
    from hil.signals import role_for

    path = Path(path)
    md = read_model_description(path)      # missing, not a zip, malformed model description: FmuError
    r = role_for(role, variant)
    entries = parse_mapping(mapping, r, file=file)
    if r.name == "platform" and platform_cfg is None:
        from hil.platform.kinematics import load_platform
        platform_cfg = load_platform()
    # parameters the bench sets itself: the platform file's, the scenario's initial speed
    bench_set = (platform_cfg.fmu_parameter_keys() if r.name == "platform" else
                 {n: (None, src) for n, src in VEHICLE_BENCH_PARAMETERS.items()})
    check_bench_parameters(r.name, parameters or {}, bench_set, bench_set, file)
    problems: list[Problem] = []
    try:
        for msg in validate_fmu(str(path)):
            problems.append(Problem("error", f"model description: {msg}"))
    except Exception as exc:  # noqa: BLE001
        problems.append(Problem("error", f"model description does not validate: {exc}"))
    if md.fmiVersion not in ("2.0", "3.0"):
        problems.append(Problem("error", f"FMI {md.fmiVersion}: only FMI 2.0 and 3.0 are supported",
                                incompatible=True))
        return problems
    if md.coSimulation is None:
        kinds = [k for k, a in (("Model Exchange", "modelExchange"), ("Scheduled Execution", "scheduledExecution"))
                 if getattr(md, a, None) is not None]
        what = "Model Exchange only" if kinds == ["Model Exchange"] else f"no Co-Simulation interface ({', '.join(kinds) or 'none'})"
        problems.append(Problem("error", f"{what}: the bench needs a Co-Simulation FMU (export it with "
                                         "Co-Simulation from the tool that made it)", incompatible=True))
    else:
        bp = _binary_problem(path, md)
        if bp is not None:
            problems.append(bp)
    variables = {v.name: v for v in md.modelVariables}
    bindings, bind_problems = bind_role(r, entries, variables, declared_units(md), str(path.name), file)
    for name, exc in bind_problems:
        problems.append(Problem("error", str(exc), name))
    failed = {n for n, _ in bind_problems}
    drives = set(ACTUATOR + SATURATED) if r.name == "platform" else set()
    if drives and not drives & (set(bindings) | failed):
        problems.append(Problem("note", f"actuators ({LEG_FORCE[0]} ... {SATURATED[-1]}): not in the FMU; "
                                        "a run reports them absent (metrics.actuators.absent; the node sends "
                                        "no LegForce frames and supervises no forces: platform_node.forces."
                                        "absent)", LEG_FORCE[0]))
    elif drives and all(n in bindings for n in LEG_FORCE):
        problems.append(Problem("note", f"actuators: the FMU offers leg forces ({LEG_FORCE[0]} ...); a run "
                                        "records its drives and their metrics (metrics.actuators) when "
                                        "it computes them (our FMU: [platform] model = \"rigid_body\"); the "
                                        "node then supervises them (over-force, I2t) and sends them in the "
                                        "LegForce123/456 frames", LEG_FORCE[0]))
    for s in r.outputs:
        if s.name in drives and not drives & (set(bindings) | failed):
            continue
        if s.name not in bindings and s.name not in failed:
            how = "derived" if s.need == "derivable" else "not used (0)" if s.need == "optional" else "missing"
            problems.append(Problem("note", f"{s.name} ({s.unit}): not in the FMU, {how}", s.name))
    if any(p.severity == "error" for p in problems):
        return problems
    # smoke co-simulation
    try:
        defaults = platform_cfg.fmu_parameters() if r.name == "platform" else {}
        keys = platform_cfg.fmu_parameter_keys() if r.name == "platform" else {}
        slave = open_role_slave(path, role, mapping, parameters, "check", variant, platform_cfg, file,
                                default_parameters=defaults, default_keys=keys)
    except ConfigError:
        raise                   # the config or the platform file: named, exit 2
    except HilError as exc:
        return problems + [Problem("error", f"cannot instantiate and initialise: {exc}")]
    try:
        if r.name == "platform":
            u_names = [f"leg{i}_len_setpoint_m" for i in range(1, 7)]
            u = [float(x) for x in platform_cfg.neutral_leg_len_m]
        else:
            u_names = [s.name for s in r.inputs]
            u = [0.0] * len(u_names)
        port_in = slave.inputs(u_names)
        out_names = [s.name for s in r.outputs]
        port_out = slave.outputs(out_names)
        n = int(round(smoke_s / dt_s))
        for k in range(n):
            port_in.set(u)
            slave.do_step(k * dt_s, dt_s)
            vals = port_out.get()
            bad = [nm for nm, v in zip(out_names, vals) if not math.isfinite(v)]
            if bad:
                problems.append(Problem("error", f"smoke run: non-finite {', '.join(bad)} at t = {(k + 1) * dt_s:g} s",
                                        bad[0]))
                break
    except HilError as exc:
        problems.append(Problem("error", f"smoke run ({smoke_s:g} s at {dt_s * 1e3:g} ms, neutral inputs): {exc}"))
    finally:
        slave.close()
    return problems


def main(argv: list[str] | None = None) -> int:
    """The ``hil check-fmu`` command; returns the exit code: 0 usable; 1 a role signal is missing or
    does not fit, or the smoke run fails; 2 the file is no usable FMU here (unreadable, not FMI 2/3,
    Model Exchange only, no binary for this machine) or a usage error."""
    parser = argparse.ArgumentParser(prog="hil check-fmu", description="Check that an FMU can fill a bench role.")
    parser.add_argument("file", type=Path, help="the .fmu")
    parser.add_argument("--role", required=True, choices=("vehicle", "platform"))
    parser.add_argument("--config", type=Path, default=None,
                        help="bench config whose [vehicle]/[platform] mapping, parameters, variant and geometry apply")
    parser.add_argument("--variant", choices=("legs", "pose"), default=None,
                        help="platform inputs: leg lengths or a 6-DOF pose (default: the config's, else legs)")
    parser.add_argument("--quiet", action="store_true", help="print errors only")
    try:
        args = parser.parse_args(argv)
    except SystemExit as exc:
        return 2 if exc.code else 0
    mapping: Mapping[str, Any] = {}
    parameters: Mapping[str, Any] = {}
    variant = args.variant or "legs"
    platform_cfg = None
    file = None
    try:
        if args.config is not None:
            from hil.config.bench import load_bench_config, resolve_path
            from hil.platform.kinematics import load_platform

            cfg = load_bench_config(args.config)
            spec = getattr(cfg, args.role)
            mapping, parameters, file = spec.mapping, spec.parameters, str(args.config)
            if args.role == "platform":
                variant = args.variant or spec.variant
                platform_cfg = load_platform(resolve_path(cfg.platform.geometry, args.config.parent))
        problems = check_fmu(args.file, args.role, mapping, variant, parameters=parameters,
                             platform_cfg=platform_cfg, file=file)
    except (FmuError, ConfigError) as exc:
        print(f"hil check-fmu: {one_line(exc)}", file=sys.stderr)
        return 2
    errors = [p for p in problems if p.severity == "error"]
    for p in problems:
        if p.severity == "error" or not args.quiet:
            print(p)
    what = f"{args.role} role" + (f" (variant {variant})" if args.role == "platform" else "")
    if errors:
        print(f"{args.file}: cannot fill the {what}: {len(errors)} problem(s)")
        return 2 if any(p.incompatible for p in errors) else 1
    print(f"{args.file}: OK, fills the {what}")
    return 0


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
