"""`prospect`: record, info, recover, replay, node, demo. Errors are one line; --debug shows tracebacks."""

from __future__ import annotations

import argparse
import json
import os
import signal
import sys
import traceback
from pathlib import Path

from prospect_flow.errors import ConfigError, ProspectError
from prospect_flow.runtime.outputs import live_output, live_outputs, output_directory


def _zenoh_args(p: argparse.ArgumentParser) -> None:
    g = p.add_argument_group("zenoh (default: peer on loopback, rendezvous port 7447 or $PROSPECT_ZENOH_PORT)")
    g.add_argument("--mode", choices=("peer", "client", "router"), default="peer",
                   help="peer: meet the other processes directly; client: only through the router of --connect; "
                   "router: route for others (default: %(default)s)")
    g.add_argument("--listen", action="append", default=[], metavar="ENDPOINT",
                   help="listen on this endpoint too, e.g. tcp/127.0.0.1:7448 (repeatable)")
    g.add_argument("--connect", action="append", default=[], metavar="ENDPOINT",
                   help="connect to this peer or router, e.g. tcp/10.0.0.2:7447 (repeatable)")
    g.add_argument("--zenoh-config", type=Path, metavar="FILE", help="a Zenoh JSON5 config (auth, TLS, ACL)")


def _zenoh_config(args):
    from prospect_flow.runtime.bus.zenoh_bus import ZenohConfig

    return ZenohConfig(mode=args.mode, listen=tuple(args.listen), connect=tuple(args.connect),
                       config_file=args.zenoh_config)


def _key_values(items: list[str], *, nested: bool) -> dict:
    out: dict = {}
    for item in items:
        key, sep, value = item.partition("=")
        if not sep or not key:
            raise ConfigError(f"--set {item!r}: expected {'NODE.KEY' if nested else 'KEY'}=VALUE")
        if nested:
            node, dot, param = key.partition(".")
            if not dot:
                raise ConfigError(f"--set {item!r}: expected NODE.KEY=VALUE")
            out.setdefault(node, {})[param] = value
        else:
            out[key] = value
    return out


def _output_path(path: Path, what: str) -> Path:
    """Refuse `..` in output paths: nothing is written outside the directory the user names."""
    if any(part == ".." for part in path.parts):
        raise ConfigError(f"{what} {path}: '..' is not allowed in output paths; name the directory directly")
    return path


_OUTPUTS = {"out": "--out", "output": "OUTPUT", "save": "--save", "dir": "DIR"}


def _force_arg(p: argparse.ArgumentParser) -> None:
    """Outputs follow runtime.outputs: refused when an input, an existing one only with --force."""
    p.add_argument("--force", action="store_true",
                   help="overwrite existing outputs (a symlink there is replaced, never followed)")


def cmd_record(args) -> int:
    import prospect_flow.topics  # noqa: F401  (the catalogue: a foreign sample on a known key gets its schema)
    from prospect_flow.runtime.recording.recorder import RecordConfig
    from prospect_flow.runtime.supervisor import run_recorder, stop_on_signals

    live_output(args.out, inputs=[args.document, args.zenoh_config], force=args.force)
    metadata = {}
    if args.document is not None:  # the scan's resolved document, written first into the recording
        from prospect_flow.rig.stored import metadata_for, read_document_text

        metadata = metadata_for(read_document_text(args.document))
    config = RecordConfig(args.out, patterns=tuple(args.topics or ["prospect/**"]), excludes=tuple(args.exclude),
                          fsync=args.fsync, metadata=metadata)
    stop = stop_on_signals()

    def ready() -> None:
        print(f"recording {', '.join(config.patterns)} to {args.out} (Ctrl-C to stop)", file=sys.stderr, flush=True)

    health = run_recorder(config, zenoh=_zenoh_config(args), stop=stop, on_ready=ready)
    print(f"wrote {health.processed} messages on {len(health.topic_counts)} topics to {args.out}; "
          f"{health.dropped} dropped", file=sys.stderr)
    return 0


def cmd_info(args) -> int:
    from prospect_flow.runtime.recording.tools import info

    result = info(args.file)
    if args.json:
        print(json.dumps(result.as_dict(), indent=2))
        return 0 if result.complete else 1
    print(f"file:      {result.path} ({result.size_bytes} bytes)")
    if not result.complete:
        print(f"WARNING:   incomplete recording: {result.salvage}; run `prospect recover`")
    print(f"duration:  {result.duration_s:.3f} s   messages: {result.message_count}   chunks: {result.chunk_count}")
    width = max((len(t.topic) for t in result.topics), default=5)
    for t in result.topics:
        print(f"  {t.topic:<{width}}  {t.count:>8}  {t.rate_hz:>9.2f} Hz  {t.schema}")
    return 0 if result.complete else 1


def cmd_recover(args) -> int:
    from prospect_flow.runtime.recording.tools import recover

    report = recover(args.input, args.output, force=args.force)
    print(f"recovered {args.output}: {report.summary_line()}")
    return 0


def cmd_replay(args) -> int:
    from prospect_flow.runtime.replay import play, verify

    if args.nodes:
        if args.out is None:
            raise ConfigError("replay --nodes needs --out OUT.mcap")
        from prospect_flow.apps.graph import reprocess_recording

        names = [n for n in args.nodes.split(",") if n]
        overrides = _key_values(args.set, nested=True)
        unknown = sorted(set(overrides) - set(names))
        if unknown:
            raise ConfigError(f"--set names node(s) not being replayed: {', '.join(unknown)}")
        result = reprocess_recording(args.input, args.out, names, overrides=overrides, seed=args.seed,
                                     force=args.force).result
        derived = ", ".join(f"{t} {n}" for t, n in sorted(result.derived.items())) or "nothing"
        print(f"reprocessed {','.join(names)}: fed {result.fed} inputs, derived {derived} -> {args.out}")
        if args.verify:
            divergence, compared = verify(args.input, args.out, result.derived_patterns())
            if divergence is not None:
                print(f"prospect: verify: first divergent message: {divergence}", file=sys.stderr)
                return 3
            print(f"verify: {sum(compared.values())} derived messages identical to the recording")
        return 0
    if args.verify or args.out or args.set:
        raise ConfigError("--out, --verify and --set go with --nodes")
    from prospect_flow.runtime.bus.zenoh_bus import ZenohBus
    from prospect_flow.runtime.supervisor import stop_on_signals

    stop = stop_on_signals()
    with ZenohBus(_zenoh_config(args)) as bus:
        result = play(args.input, bus, rate=args.rate, max_speed=args.max_speed, patterns=args.topics or None,
                      loop=args.loop, start_s=args.start, stop=stop)
        bus.barrier()  # every recorder has written what we sent
    print(f"published {result.published} messages on {len(result.counts)} topics")
    return 0


def cmd_node(args) -> int:
    """One node until SIGINT, SIGTERM or SIGHUP (exit 0: a requested stop), or until the ProcessGroup
    that started it dies (run_node watches it)."""
    from prospect_flow.apps.graph import node_specs
    from prospect_flow.rig.document import default_document, load_document
    from prospect_flow.runtime.supervisor import run_node, stop_on_signals

    # only this node's parameters are checked (and its class imported): the launcher checked the rest
    doc = load_document(args.config, only=[args.name]) if args.config is not None else default_document()
    if args.name not in doc.names():
        doc = doc.with_nodes((*doc.names(), args.name))
    doc = doc.with_overrides({args.name: _key_values(args.set, nested=False)}).resolved(only=[args.name])
    spec, = node_specs(doc, [args.name], seed=args.seed)
    stop = stop_on_signals()
    run_node(spec, zenoh=_zenoh_config(args), stop=stop)
    return 0


class _NodeHelp(argparse.Action):
    """`node --help`: the options and every installed node; `node NAME --help` (NAME parsed already):
    NAME's parameters. The node table is read only here: loading every node class takes most of a second."""

    def __init__(self, option_strings, dest=argparse.SUPPRESS, default=argparse.SUPPRESS, help=None) -> None:
        super().__init__(option_strings, dest=dest, default=default, nargs=0, help=help)

    def __call__(self, parser, namespace, values, option_string=None) -> None:
        import shutil

        from prospect_flow.apps.node_table import node_help, node_list

        width = max(60, shutil.get_terminal_size().columns - 2)  # as argparse wraps
        name = getattr(namespace, "name", None)
        if name is None:
            parser.epilog = node_list(width)
            parser.print_help()
            parser.exit()
        try:
            text = node_help(name, width)
        except ProspectError as e:
            parser.exit(2, f"prospect: error: {e}\n")
        parser.print_usage()
        print(f"\n{text}")
        parser.exit()


def cmd_demo(args) -> int:
    from prospect_flow.apps.demo import run_demo
    from prospect_flow.runtime.supervisor import Stopped, stop_on_signals

    stop_on_signals(escalate=True)  # a stop signal unwinds at once: every child stopped, the files closed
    try:
        res = run_demo(args.out, seed=args.seed, samples=args.samples, in_process=args.in_process,
                       log=lambda s: print(s, file=sys.stderr))
    except Stopped as e:
        partial = args.out / "demo.mcap"
        print(f"demo stopped by {e}: " + (f"partial recording {partial}" if partial.exists() else "nothing recorded"),
              file=sys.stderr)
        return e.exit_code
    print(f"recorded {res.recording}:")
    for topic, n in res.counts.items():
        print(f"  {topic:<36} {n:>6}")
    print(f"replayed the calibrator into {res.replayed}: {res.verified} derived messages identical to the live run")
    print(f"two replays byte-identical: {'yes' if res.deterministic else 'NO'}")
    return 0 if res.deterministic else 3


def cmd_experiment(args) -> int:
    from prospect_flow.apps import experiments
    from prospect_flow.rig.document import load_document

    document = load_document(args.config) if args.config is not None else None
    return experiments.run(args.name, out=args.out, seed=args.seed, quick=args.quick, document=document,
                           force=args.force, inputs=[args.config])


def cmd_router(args) -> int:
    from prospect_flow.runtime.bus.zenoh_bus import ZenohBus, ZenohConfig
    from prospect_flow.runtime.supervisor import stop_on_signals

    config = ZenohConfig(mode="router", listen=tuple(args.listen), config_file=args.zenoh_config)
    stop = stop_on_signals()
    with ZenohBus(config):
        print(f"zenoh router up ({', '.join(args.listen) or 'endpoints from ' + str(args.zenoh_config)})",
              file=sys.stderr, flush=True)
        stop.wait()
    return 0


def cmd_security_config(args) -> int:
    from prospect_flow.apps.security import write_security_config

    paths = write_security_config(args.dir, listen=args.listen, force=args.force)
    print(f"wrote {paths['router']}, {paths['credentials']} and {len(paths) - 2} role configs in {args.dir}")
    return 0


def cmd_check(args) -> int:
    from prospect_flow.apps.check import check

    report = check(args.file)
    violations, looked = report
    for v in violations:
        print(f"prospect: check: {v}", file=sys.stderr)
    rules = ", ".join(f"{rule} {n}" for rule, n in sorted(looked.items()))
    print(f"{'FAILED' if violations else 'ok'}: {len(violations)} violation(s); checked {rules}")
    least = report.min_clearance_m
    if least is not None:
        print(f"minimum clearance of the end effector to the planner's occupancy: {least * 1e3:.1f} mm "
              "(acquisitions and arm paths; the cells read up to one cell short of the surface)")
    return 1 if violations else 0


def cmd_export(args) -> int:
    from prospect_flow import topics
    from prospect_flow.rig.stored import stored_scan_id
    from prospect_flow.runtime.recording.reader import RecordingReader
    from prospect_flow.spectral.export import ExportFormat, acquisition_log, export_cloud
    from prospect_flow.spectral.storage import load_mcap

    fmt = ExportFormat(args.format)
    out = args.out if args.out is not None else args.file.with_suffix("." + fmt.value)
    cloud = load_mcap(args.file, index=args.index)
    with RecordingReader(args.file) as reader:
        acquisitions = [rec.envelope.decode() for rec in reader.messages([topics.ACQUISITION.key])]
        scan_id = stored_scan_id(reader.metadata(), source=str(args.file))
    log = acquisition_log(cloud, acquisitions)
    paths = export_cloud(cloud, out, fmt, log=log, force=args.force, inputs=[args.file],
                         description=f"prospect_flow 4D cloud of {args.file.name}" + (f" (scan {scan_id})" if scan_id
                                                                                       else ""))
    print(f"exported {len(cloud)} points ({int(cloud.observed.sum())} observed, {cloud.wavelengths_nm.size} bands) "
          f"and {len(log)} acquisitions to {', '.join(str(p) for p in paths)}")
    return 0


def cmd_foxglove(args) -> int:
    from prospect_flow.runtime.supervisor import stop_on_signals
    from prospect_flow.viz.foxglove_live import BridgeConfig, run_bridge

    config = BridgeConfig(host=args.host, port=args.port, patterns=tuple(args.topics or ["prospect/**"]))
    stop = stop_on_signals()

    def ready(bridge) -> None:
        print(f"foxglove: serving {', '.join(config.patterns)} at {bridge.url} (open it in the Foxglove app: "
              "Open connection > Foxglove WebSocket; layout: config/foxglove-layout.json); Ctrl-C to stop",
              file=sys.stderr, flush=True)

    forwarded, refused = run_bridge(config, zenoh=_zenoh_config(args), stop=stop, on_ready=ready)
    print(f"forwarded {sum(forwarded.values())} messages on {len(forwarded)} topics"
          + (f"; refused {sum(refused.values())} of the wrong type" if refused else ""))
    return 0


def cmd_sweep(args) -> int:
    from prospect_flow.apps.sweep import format_sweep, parse_sets, run_sweep

    nodes = [n for n in args.nodes.split(",") if n]
    results = run_sweep(args.recordings, parse_sets(args.set), args.out, nodes=nodes, scheduler=args.scheduler,
                        workers=args.workers, seed=args.seed, force=args.force,
                        log=lambda line: print(line, file=sys.stderr, flush=True))
    print(format_sweep(results, args.out))
    return 0


def cmd_view(args) -> int:
    """A recording, or the bus (--live), in a Rerun viewer (spawned, or --viewer URL), or an .rrd (--save); where
    no viewer can open, one line and FILE.rrd beside the recording."""
    from prospect_flow.viz.rerun_live import NoViewer, no_viewer_line, open_command, run_live, viewer_sink
    from prospect_flow.viz.rerun_view import build_view

    if args.live:
        if args.file is not None or args.save is not None:
            raise ConfigError("view --live shows the running bus: FILE.mcap and --save go without it")
        try:
            sink = viewer_sink(args.viewer)
        except NoViewer as e:
            raise ConfigError(f"no Rerun viewer can open here ({e}); start one where there is a display and "
                              "give --viewer rerun+http://HOST:9876/proxy") from None
        from prospect_flow.runtime.supervisor import stop_on_signals

        stop = stop_on_signals()
        where = args.viewer or "the Rerun viewer"

        def ready() -> None:
            print(f"rerun: showing the bus live in {where}; Ctrl-C to stop", file=sys.stderr, flush=True)

        stats = run_live(sink, zenoh=_zenoh_config(args), stop=stop, on_ready=ready)
    elif args.file is None:
        raise ConfigError("view: give FILE.mcap, or --live to show the running bus")
    elif args.save is not None:
        where = args.save
        stats = build_view(args.file, args.save, force=args.force)
    else:
        try:
            sink = viewer_sink(args.viewer)
        except NoViewer as e:
            where = args.file.with_suffix(".rrd")
            if where.exists() and not args.force:
                raise ConfigError(f"no Rerun viewer can open here ({e}) and {where} exists: open it with "
                                  f"{open_command(where)}, or give --force to rebuild it") from None
            stats = build_view(args.file, where, force=args.force)
            print(no_viewer_line(str(e), [where]), file=sys.stderr)
        else:
            where = args.viewer or "the Rerun viewer"
            stats = build_view(args.file, viewer=sink)
    print(f"logged {sum(stats.logged.values())} entries on {len(stats.logged)} entities to {where}")
    return 0


def _matrix(text: str) -> tuple[tuple[float, ...], ...]:
    """`--to-base`: "identity" or 16 numbers, row-major, comma- or space-separated."""
    if text.strip().lower() == "identity":
        return tuple(tuple(1.0 if i == j else 0.0 for j in range(4)) for i in range(4))
    try:
        values = [float(v) for v in text.replace(",", " ").split()]
    except ValueError:
        raise ConfigError(f"--to-base {text!r}: expected 'identity' or 16 numbers (a 4x4 matrix, row-major)") from None
    if len(values) != 16:
        raise ConfigError(f"--to-base: expected 16 numbers (a 4x4 matrix, row-major), got {len(values)}")
    return tuple(tuple(values[4 * i: 4 * i + 4]) for i in range(4))


def cmd_plan(args) -> int:
    import dataclasses

    from prospect_flow.apps.plan import file_document, plan_cloud
    from prospect_flow.apps.scan import scan_document
    from prospect_flow.rig.config import check_rigid
    from prospect_flow.rig.document import load_document

    if not args.cloud.exists():
        raise ConfigError(f"{args.cloud}: no such file or directory")
    # plan_cloud writes plan.mcap (and plan.rrd) under these names: checked and cleared here by the rule
    names = ("plan.mcap",) if args.no_view else ("plan.mcap", "plan.rrd")
    live_outputs([args.out / n for n in names], inputs=[args.cloud, args.config], force=args.force)
    doc = load_document(args.config) if args.config is not None else None
    doc = scan_document(doc, mode=args.mode, voxel_m=args.voxel)
    camera = doc.rig.camera
    if args.to_base is not None:
        matrix = _matrix(args.to_base)
        check_rigid(matrix, "--to-base")
        camera = dataclasses.replace(camera, to_base=matrix)
    if args.scale_m is not None:
        camera = dataclasses.replace(camera, file=dataclasses.replace(camera.file, scale_m=args.scale_m))
    doc = file_document(dataclasses.replace(doc, rig=dataclasses.replace(doc.rig, camera=camera)), args.cloud)
    with output_directory(args.out):  # removed again if the plan fails before writing into it
        res = plan_cloud(doc, args.out, view=not args.no_view)
    print(f"{args.cloud}: {res.points} points, object cloud {res.object_points} points")
    print(f"planned {res.planned} viewpoints, coverage {res.coverage:.3f}"
          + "".join(f"; dropped {n} x {reason}" for reason, n in sorted(res.dropped.items())))
    print(f"wrote {res.recording}" + (f" and {res.view}" if res.view else ""))
    return 0


class _Progress:
    """A rich progress bar over viewpoints, fed by scan events (on the bus's worker thread)."""

    def __init__(self) -> None:
        from rich.progress import Progress

        self.bar = Progress(transient=False)
        self.task = None

    def start(self, total: int) -> None:
        if self.task is not None:
            self.bar.update(self.task, total=total)
            return
        self.bar.start()
        self.task = self.bar.add_task("viewpoints", total=total)

    def advance(self) -> None:
        if self.task is not None:
            self.bar.advance(self.task)

    def stop(self) -> None:
        self.bar.stop()


def cmd_emulate(args) -> int:
    """The emulated hardware of a rig with an [emulator] section, alone (prospect scan starts its own)."""
    from prospect_flow.apps.scan import emulated
    from prospect_flow.rig.document import load_document
    from prospect_flow.runtime.supervisor import stop_on_signals

    doc = load_document(args.config)
    if not doc.rig.emulator.enabled:
        raise ConfigError(f"{args.config}: no [emulator] section with a socket: nothing to emulate "
                          "(see config/rig.emulated.toml)")
    stop = stop_on_signals()
    doc = doc if args.seed is None else doc.with_scan(seed=args.seed)
    with emulated(doc, log=lambda line: print(f"{line} (seed {doc.seed}); Ctrl-C to stop", file=sys.stderr,
                                              flush=True)):
        stop.wait()
    return 0


def cmd_scan(args) -> int:
    """Exit 0 finished; 3 aborted (by an e-stop: "scan stopped by e-stop: REASON"); 128 + N stopped by
    signal N (130 SIGINT, 143 SIGTERM, 129 SIGHUP), the partial recording, 4D cloud and view saved; 2 an error."""
    from prospect_flow.apps.scan import run_scan, scan_document
    from prospect_flow.messages import pb
    from prospect_flow.rig.document import load_document
    from prospect_flow.runtime.supervisor import Stopped, stop_on_signals

    if args.config is not None and not args.print_config:  # the scan writes its resolved document beside the recording
        from prospect_flow.runtime.outputs import same_file

        if same_file(args.config, args.out / "scan.toml"):
            raise ConfigError(f"--config {args.config} is where this scan writes its resolved document "
                              f"({args.out / 'scan.toml'}): give another --out, or copy the file")
    document = load_document(args.config) if args.config is not None else None
    if args.print_config:
        doc = scan_document(document, scene=args.scene, mode=args.mode, voxel_m=args.voxel, seed=args.seed,
                            camera_scale=args.camera_scale)
        sys.stdout.write(doc.to_toml())
        return 0
    stop = stop_on_signals(escalate=True)
    progress = _Progress()
    try:
        import shlex

        prefixes = {}
        for item in args.launch_prefix:
            node, sep, command = item.partition("=")
            if not sep or not node or not command:
                raise ConfigError(f"--launch-prefix {item!r}: expected NODE=COMMAND, e.g. sim='ssh robot-pc'")
            prefixes[node] = shlex.split(command)
        res = run_scan(args.out, document=document, scene=args.scene, mode=args.mode, voxel_m=args.voxel,
                       seed=args.seed, in_process=args.in_process, camera_scale=args.camera_scale,
                       connect=args.connect, prefixes=prefixes, zenoh_config=args.zenoh_config,
                       live=args.view, viewer_url=args.viewer,
                       log=lambda s: print(s, file=sys.stderr), progress=progress, stop=stop, force=args.force)
    except Stopped as e:  # before the scan ran, or a second signal: the children are stopped, the files closed
        progress.stop()
        partial = args.out / "scan.mcap"
        print(f"scan stopped by {e}: " + (f"recording {partial} (closed; no summary or view made)"
                                          if partial.exists() else "nothing recorded"), file=sys.stderr)
        return e.exit_code
    finally:
        progress.stop()
    state = "finished" if res.finished else "stopped" if res.stopped_by else "ABORTED"
    print(f"scan {state}: {res.planned} viewpoints planned, {res.done} done, {res.skipped} skipped")
    for reason, n in sorted(res.reasons.items()):
        print(f"  {n:>4} x {reason}")
    print(f"coverage: planned {res.coverage_planned:.3f}, observed {res.observed_fraction:.3f} of the object cloud")
    print(f"time: {res.sim_duration_s:.1f} s on the rig's clock in {res.wall_s:.1f} s wall")
    if res.undecodable:
        print(f"skipped {sum(res.undecodable.values())} sample(s) that did not decode: "
              + ", ".join(f"{n} on {topic}" for topic, n in sorted(res.undecodable.items())))
    for problem in res.unreadable:
        print(f"could not read a segment: {problem}")
    if res.crashed:
        print(f"processes that died during the scan: {', '.join(res.crashed)}")
    if res.acquisitions < res.done:
        print(f"WARNING: {res.done - res.acquisitions} of the {res.done} acquisitions are not in the recording "
              "(made while no recorder wrote)")
    files = ", ".join(str(p) for p in res.segments)
    views = ", ".join(str(p) for p in res.views)
    if res.stopped_by:
        cloud = "partial 4D cloud" if res.cloud else "no 4D cloud"
        saved = f"{cloud} and view {views}" if views else cloud
        print(f"scan stopped by {res.stopped_by}: partial recording {files}, {saved}")
        return stop.exit_code
    if len(res.segments) > 1:
        print(f"the recorder was restarted: the recording is {len(res.segments)} segments, in order")
    print(f"wrote {files}" + (f" and {views}" if views else ""))
    if res.abort_reason == pb.SKIP_ESTOP:
        print(f"scan stopped by e-stop: {res.estop_reason}" if res.estop_reason
              else f"scan stopped by e-stop (the sequencer: {res.abort_detail})")
    return 0 if res.finished else 3


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="prospect", description="PROSPECT robot spectroscopy dataflow")
    p.add_argument("--debug", action="store_true", help="show tracebacks")
    sub = p.add_subparsers(dest="command", required=True)

    r = sub.add_parser("record", help="record bus topics to MCAP")
    r.add_argument("out", type=Path, metavar="OUT.mcap", help="the recording to write")
    r.add_argument("--topics", nargs="+", metavar="PATTERN", help="key expressions (default: prospect/**)")
    r.add_argument("--exclude", nargs="+", default=[], metavar="PATTERN",
                   help="key expressions not to record, e.g. 'prospect/camera/**' (default: none)")
    r.add_argument("--fsync", action="store_true", help="fsync every chunk (survives power loss, slower)")
    _force_arg(r)
    r.add_argument("--document", type=Path, metavar="SCAN.toml", help="store this scan document in the recording")
    _zenoh_args(r)
    r.set_defaults(func=cmd_record)

    i = sub.add_parser("info", help="what a recording holds")
    i.add_argument("file", type=Path, metavar="FILE.mcap", help="the recording")
    i.add_argument("--json", action="store_true",
                   help="print it as JSON: per topic count, rate_hz, schema; metadata, attachments, problems")
    i.set_defaults(func=cmd_info)

    rc = sub.add_parser("recover", help="salvage a truncated or corrupt recording")
    rc.add_argument("input", type=Path, metavar="INPUT.mcap", help="the damaged recording (only read)")
    rc.add_argument("output", type=Path, metavar="OUTPUT.mcap", help="the salvaged recording to write")
    _force_arg(rc)
    rc.set_defaults(func=cmd_recover)

    rp = sub.add_parser("replay", help="re-publish a recording, or reprocess it through nodes")
    rp.add_argument("input", type=Path, metavar="INPUT.mcap", help="the recording")
    speed = rp.add_mutually_exclusive_group()
    speed.add_argument("--rate", type=float, default=1.0, metavar="X",
                       help="playback speed: 2 plays twice as fast, 0.5 at half speed (default: %(default)s)")
    speed.add_argument("--max-speed", action="store_true",
                       help="as fast as every recorder on the bus keeps up, nothing lost (instead of --rate)")
    rp.add_argument("--topics", nargs="+", metavar="PATTERN",
                    help="publish only these key expressions (default: every topic)")
    rp.add_argument("--loop", action="store_true", help="start over at the end, until Ctrl-C")
    rp.add_argument("--start", type=float, default=0.0, metavar="S",
                    help="skip the first S seconds of the recording (default: %(default)s)")
    rp.add_argument("--nodes", metavar="NAME[,NAME]", help="reprocess instead: feed these nodes their recorded "
                    "inputs (`prospect node --help` lists them)")
    rp.add_argument("--out", type=Path, metavar="OUT.mcap", help="with --nodes: the recording of what they derive")
    _force_arg(rp)
    rp.add_argument("--verify", action="store_true", help="with --nodes: compare derived topics with the recording")
    rp.add_argument("--set", action="append", default=[], metavar="NODE.KEY=VALUE",
                    help="with --nodes: override a node parameter, e.g. annotator.epsilon_m=0.008 (repeatable; "
                    "`prospect node NODE --help` lists them)")
    rp.add_argument("--seed", type=int, help="with --nodes: override the recorded seeds")
    _zenoh_args(rp)
    rp.set_defaults(func=cmd_replay)

    n = sub.add_parser("node", help="run one node over Zenoh", add_help=False,
                       formatter_class=argparse.RawDescriptionHelpFormatter)
    n.add_argument("-h", "--help", action=_NodeHelp,
                   help="show this help and the nodes; after NAME: that node's parameters, and exit")
    n.add_argument("name", metavar="NAME", help="the node to run (listed below)")
    n.add_argument("--config", type=Path, metavar="SCAN.toml",
                   help="the scan document (default: the built-in simulated boulder)")
    n.add_argument("--seed", type=int, help="override the document's [scan].seed")
    n.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                   help="override one of the node's parameters (repeatable; `prospect node NAME --help` lists them)")
    _zenoh_args(n)
    n.set_defaults(func=cmd_node)

    s = sub.add_parser("scan", help="run one scan (simulated rig by default) and record it")
    s.add_argument("--config", "--rig", type=Path, metavar="SCAN.toml", dest="config",
                   help="the scan document (a rig file alone is one: the default nodes run on that rig)")
    s.add_argument("--print-config", action="store_true", help="print the resolved scan document and exit")
    s.add_argument("--scene", choices=("boulder", "checker", "slab"),
                   help="the simulated object (sim.scene; default: the document's, boulder)")
    s.add_argument("--mode", choices=("normal", "three-axis", "no-rotation", "arm-assisted"),
                   help="how the probe meets each normal (nodes.planner.mode; default: the document's, arm-assisted; "
                        "three-axis and no-rotation are the paper's ablations)")
    s.add_argument("--voxel", type=float, metavar="M",
                   help="one viewpoint per voxel of M metres (nodes.planner.voxel_m; default 0.05, the paper's sparse "
                        "scans; 0.01 its dense ones)")
    s.add_argument("--seed", type=int, help="the seed of every node and the simulated world (scan.seed; default 0)")
    s.add_argument("--out", type=Path, default=Path("out/scan"),
                   help="writes scan.mcap, scan.rrd and scan.toml here (default: %(default)s)")
    _force_arg(s)
    s.add_argument("--in-process", action="store_true",
                   help="every node in this process on a deterministic in-process bus (default: a process each, "
                        "over Zenoh)")
    s.add_argument("--camera-scale", type=float, metavar="S",
                   help="the simulated depth camera's resolution factor (sim.camera.scale; default 1)")
    s.add_argument("--connect", metavar="ENDPOINT", help="run every process as a client of this Zenoh router")
    s.add_argument("--launch-prefix", action="append", default=[], metavar="NODE=COMMAND",
                   help="start NODE with COMMAND before it (another host: ssh, ip netns exec)")
    s.add_argument("--zenoh-config", type=Path, metavar="FILE", help="with --connect: a Zenoh config for every process")
    s.add_argument("--view", action="store_true", help="stream the scan to a Rerun viewer as it happens (spawned: "
                   "the rerun beside this Python); scan.rrd is written either way")
    s.add_argument("--viewer", metavar="URL", help="with --view: a running Rerun viewer instead, e.g. "
                   "rerun+http://127.0.0.1:9876/proxy")
    s.set_defaults(func=cmd_scan)

    em = sub.add_parser("emulate", help="run a rig's emulated hardware (HIL: config/rig.emulated.toml)")
    em.add_argument("--config", "--rig", type=Path, required=True, metavar="RIG.toml", dest="config",
                    help="a scan document or rig file with an [emulator] section")
    em.add_argument("--seed", type=int, help="the world's seed (default: the document's scan.seed)")
    em.set_defaults(func=cmd_emulate)

    pl = sub.add_parser("plan", help="plan viewpoints (Algorithm 1) on a point cloud file, no robot needed")
    pl.add_argument("cloud", type=Path, metavar="CLOUD", help="PLY, PCD, XYZ or NPZ (metres, camera frame)")
    pl.add_argument("--config", type=Path, metavar="SCAN.toml",
                    help="the scan document: geometry, planner, camera (default: the built-in one)")
    pl.add_argument("--to-base", metavar="MATRIX", help="camera -> arm base transform: 'identity' or 16 numbers "
                    "row-major (default: the document's camera.to_base)")
    pl.add_argument("--scale-m", type=float, metavar="S", help="metres per unit of the file, a cloud in mm: 0.001 "
                    "(default: the document's camera.file.scale_m)")
    pl.add_argument("--mode", choices=("normal", "three-axis", "no-rotation", "arm-assisted"),
                    help="the planner's mode (default: the document's nodes.planner.mode; `prospect node planner "
                    "--help` says what each does)")
    pl.add_argument("--voxel", type=float, metavar="M",
                    help="one viewpoint per voxel of M metres (default: the document's nodes.planner.voxel_m)")
    pl.add_argument("--out", type=Path, default=Path("out/plan"), metavar="DIR",
                    help="writes plan.mcap and plan.rrd here (default: %(default)s)")
    pl.add_argument("--no-view", action="store_true", help="do not write the Rerun view")
    _force_arg(pl)
    pl.set_defaults(func=cmd_plan)

    e = sub.add_parser("experiment", help="the paper's experiments on the simulated rig")
    e.add_argument("name", choices=("ablation", "alignment", "kinematics"),
                   help="ablation: every scene in every planner mode (Table I); alignment: nominal, lifted and "
                   "tilted probe over a ColorChecker patch (Fig. 7); kinematics: commanded vs true platform poses")
    e.add_argument("--out", type=Path, default=Path("out/experiment"), metavar="DIR",
                   help="its tables and plots (default: %(default)s)")
    e.add_argument("--seed", type=int, default=0, help="the simulated world's seed (default: %(default)s)")
    e.add_argument("--config", type=Path, metavar="SCAN.toml", help="the rig to run on (default: the built-in one)")
    e.add_argument("--quick", action="store_true", help="fewer viewpoints/poses (for tests)")
    e.add_argument("--force", action="store_true", help="write into a non-empty --out, replacing its files")
    e.set_defaults(func=cmd_experiment)

    ro = sub.add_parser("router", help="run a Zenoh router (several machines; auth + access control)")
    ro.add_argument("--listen", action="append", default=[], metavar="ENDPOINT",
                    help="listen here, e.g. tcp/0.0.0.0:7447 (repeatable; default: the --zenoh-config's endpoints)")
    ro.add_argument("--zenoh-config", type=Path, metavar="FILE",
                    help="a Zenoh JSON5 config, e.g. router.json5 of `prospect security-config` (auth, TLS, ACL)")
    ro.set_defaults(func=cmd_router)

    sc = sub.add_parser("security-config", help="write router, credentials and per-role Zenoh configs")
    sc.add_argument("dir", type=Path, metavar="DIR", help="the directory to write them into (files mode 0600)")
    sc.add_argument("--listen", default="tcp/127.0.0.1:7447", metavar="ENDPOINT",
                    help="where the router listens and the roles connect (default: %(default)s)")
    _force_arg(sc)
    sc.set_defaults(func=cmd_security_config)

    c = sub.add_parser("check", help="verify a scan log's invariants")
    c.add_argument("file", type=Path, metavar="FILE.mcap", help="a scan's recording (exit 1: a violation)")
    c.set_defaults(func=cmd_check)

    ex = sub.add_parser("export", help="write a recording's 4D cloud as PLY, CSV, NPZ, ENVI or Parquet",
                        description="The 4D cloud (points, observation counts, mean reflectance per band, the "
                        "wavelengths) and the acquisition log (probe pose, ToF, cone depth, spectrum, points) in "
                        "another tool's format; see prospect_flow/spectral/export.py for the files of each.")
    ex.add_argument("file", type=Path, metavar="SCAN.mcap", help="a scan's recording (with its 4D cloud)")
    ex.add_argument("--format", choices=("ply", "csv", "npz", "envi", "parquet"), required=True,
                    help="ply: Open3D/CloudCompare; csv: a row per point (+ .acquisitions.csv); npz: numpy, the "
                    "whole log; envi: spectral-python/ENVI (image + points + spectral library); parquet: pyarrow")
    ex.add_argument("--out", type=Path, metavar="FILE", help="the file to write (default: SCAN with the format's "
                    "suffix)")
    ex.add_argument("--index", type=int, default=-1, help="which 4D cloud of the recording (default: %(default)s, "
                    "the last: the final cloud)")
    ex.add_argument("--force", action="store_true", help="overwrite existing outputs")
    ex.set_defaults(func=cmd_export)

    fx = sub.add_parser("foxglove", help="serve the bus to the Foxglove app (live, WebSocket)",
                        description="Join a scan's Zenoh network and bridge it to the official foxglove-sdk "
                        "WebSocket server: every topic with its protobuf schema. Layout: config/foxglove-layout.json.")
    fx.add_argument("--host", default="127.0.0.1", help="address to listen on (default: %(default)s, loopback)")
    fx.add_argument("--port", type=int, default=8765, help="WebSocket port (default: %(default)s)")
    fx.add_argument("--topics", nargs="+", metavar="PATTERN", help="key expressions (default: prospect/**)")
    _zenoh_args(fx)
    fx.set_defaults(func=cmd_foxglove)

    sw = sub.add_parser("sweep", help="reprocess recordings for every combination of parameter values (Dask)",
                        description="Every recording x every combination of the --set values, each a `replay "
                        "--nodes` run as a Dask task; a table (CSV) and a plot (PNG) of observed coverage, points "
                        "annotated and SAM between overlapping footprints, byte-identical for the same sweep.")
    sw.add_argument("recordings", type=Path, nargs="+", metavar="SCAN.mcap", help="the recordings to reprocess")
    sw.add_argument("--set", action="append", default=[], metavar="NODE.KEY=V1,V2,...",
                    help="values to sweep, e.g. annotator.epsilon_m=0.002,0.004,0.008 (repeat for a product)")
    sw.add_argument("--nodes", default="planner,calibrator,annotator",
                    help="nodes to reprocess (default: %(default)s)")
    sw.add_argument("--out", type=Path, default=Path("out/sweep"), metavar="DIR",
                    help="results (default: %(default)s)")
    sw.add_argument("--scheduler", metavar="tcp://HOST:8786",
                    help="a running Dask scheduler (default: a local cluster on loopback)")
    sw.add_argument("--workers", type=int, default=2, help="local cluster worker processes (default: %(default)s)")
    sw.add_argument("--seed", type=int, help="override the recorded seeds")
    sw.add_argument("--force", action="store_true", help="overwrite an existing sweep in --out")
    sw.set_defaults(func=cmd_sweep)

    v = sub.add_parser("view", help="inspect a recording, or the running bus (--live), in Rerun",
                       description="The scan's Rerun view (4D cloud, footprints, spectra, ToF, servo, health) in a "
                       "viewer spawned here (the rerun beside this Python) or at --viewer URL. Where no viewer can "
                       "open (no display), one line says so and FILE.rrd is written beside the recording.")
    v.add_argument("file", type=Path, nargs="?", metavar="FILE.mcap", help="the recording (not with --live)")
    v.add_argument("--save", type=Path, metavar="FILE.rrd", help="write an .rrd instead of showing it in a viewer")
    v.add_argument("--live", action="store_true", help="show the running bus as it happens (joins the scan's "
                   "Zenoh network, see the zenoh options); Ctrl-C to stop")
    v.add_argument("--viewer", metavar="URL", help="a running Rerun viewer, e.g. rerun+http://127.0.0.1:9876/proxy "
                   "(default: spawn one)")
    _force_arg(v)
    _zenoh_args(v)
    v.set_defaults(func=cmd_view)

    d = sub.add_parser("demo", help="record -> replay -> verify with the demo spectrometer and calibrator")
    d.add_argument("--out", type=Path, default=Path("out/demo"), metavar="DIR",
                   help="demo.mcap and the replays go here (default: %(default)s)")
    d.add_argument("--seed", type=int, default=0, help="the run's seed (default: %(default)s)")
    d.add_argument("--samples", type=int, default=40,
                   help="sample spectra after the dark and white references (default: %(default)s)")
    d.add_argument("--in-process", action="store_true", help="one process, in-process bus")
    d.set_defaults(func=cmd_demo)
    return p


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        for attr, what in _OUTPUTS.items():
            if isinstance(getattr(args, attr, None), Path):
                _output_path(getattr(args, attr), what)
        code = args.func(args)
        sys.stdout.flush()  # a closed pipe (`prospect info X | head`) shows here, not at exit
        return code
    except BrokenPipeError:
        if not _stdout_broken():
            return _error(args, "a pipe closed")
        # the reader went away: quiet, like a tool killed by SIGPIPE (the Python docs' recipe)
        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
        return 128 + signal.SIGPIPE
    except ProspectError as e:
        return _error(args, str(e))
    except OSError as e:  # one the command did not name itself: the file and the reason
        return _error(args, f"{e.filename}: {e.strerror}" if e.filename and e.strerror else e.strerror or str(e))
    except KeyboardInterrupt:
        return 130


def _error(args, message: str) -> int:
    if args.debug:
        traceback.print_exc()
    try:
        print(f"prospect: error: {message}", file=sys.stderr)
    except OSError:
        pass  # stderr is gone too
    return 2


def _stdout_broken() -> bool:
    """Whether stdout is a pipe (or socket) nobody reads any more: POLLERR on its write end."""
    import select

    try:
        poll = select.poll()
        poll.register(sys.stdout.fileno(), select.POLLOUT)
        return any(events & (select.POLLERR | select.POLLHUP) for _, events in poll.poll(0))
    except (OSError, ValueError):  # no real stdout (captured by a test)
        return False


if __name__ == "__main__":
    sys.exit(main())
