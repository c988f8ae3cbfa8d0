"""FürElise Studio: the application and its command line (the contract's commands).

Every command exits 0 on success and 2 on bad input, with one line on stderr that names the file
and what is wrong. Progress goes to stderr; ``--json`` output goes to stdout alone.
"""

from __future__ import annotations

import argparse
import sys
import warnings
from collections.abc import Sequence
from pathlib import Path

from pipeline.core.errors import InputError

EXIT_OK = 0
#: A bug: one line on stderr, the traceback in a log file.
EXIT_BUG = 1
EXIT_BAD_INPUT = 2
#: The reader of stdout went away (128 + SIGPIPE, as a shell reports a piped command).
EXIT_BROKEN_PIPE = 141


class _OneLineParser(argparse.ArgumentParser):
    """argparse that reports a usage error in one line (and exit status 2), as the contract asks."""

    def error(self, message: str) -> None:  # type: ignore[override]
        self.exit(EXIT_BAD_INPUT, f"{self.prog}: {message} (see --help)\n")


def build_parser() -> argparse.ArgumentParser:
    from pipeline.stages import STAGES

    parser = _OneLineParser(prog="main.py", description=__doc__.splitlines()[0])
    commands = parser.add_subparsers(dest="command", parser_class=_OneLineParser)

    open_ = commands.add_parser("open", help="open a session in the application")
    open_.add_argument("session", help="session folder or its session.json")
    open_.add_argument(
        "--screenshot", metavar="PNG", help="render the main window once loaded, save it, and exit"
    )
    open_.set_defaults(handler=_open)

    demo = commands.add_parser("demo", help="write a synthetic capture session")
    demo.add_argument("out", help="folder to write the session to")
    demo.add_argument("--piece", metavar="MIDI", help="MIDI file to perform (default: built-in)")
    demo.add_argument("--seconds", type=float, default=20.0, help="length to keep (s)")
    demo.add_argument("--seed", type=int, default=0)
    demo.add_argument("--cameras", type=int, default=5)
    demo.add_argument("--size", default="640x360", metavar="WxH", type=_size)
    demo.add_argument(
        "--detections",
        choices=("realistic", "noise"),
        help="the detections' model: what the built-in detector does, measured (realistic), or "
        "Gaussian noise with random misses and outliers (noise, with the three options below)",
    )
    demo.add_argument("--noise-px", type=float, default=2.0)
    demo.add_argument("--miss-rate", type=float, default=0.05)
    demo.add_argument("--outlier-rate", type=float, default=0.03)
    demo.add_argument(
        "--detect",
        action="store_true",
        help="run the built-in detector on the rendered videos: its keypoints replace the model's",
    )
    demo.add_argument("--no-video", action="store_true")
    demo.add_argument(
        "--world",
        choices=("piano", "board"),
        default="piano",
        help="the calibration's world: the piano frame in metres (default), or a board's frame "
        "in millimetres as anipose writes it (the true pose under ground_truth/)",
    )
    demo.set_defaults(handler=_demo)

    corpus = commands.add_parser(
        "corpus", help="write training motion and MIDI in the FürElise dataset layout"
    )
    corpus.add_argument("out", help="folder to write the corpus to (new, empty, or a corpus)")
    corpus.add_argument("--midi", nargs="+", default=[], metavar="FILE", help="MIDI files to play")
    corpus.add_argument(
        "--exercises",
        action="store_true",
        help="generated scales, arpeggios, chords, octaves and Hanon-like patterns",
    )
    corpus.add_argument(
        "--chorales",
        type=int,
        default=0,
        metavar="N",
        help="the first N Bach chorales of music21's corpus",
    )
    corpus.add_argument(
        "--minutes",
        type=float,
        default=None,
        metavar="M",
        help="stop once M minutes of motion are planned (exercises: M or 60)",
    )
    corpus.add_argument("--seed", type=int, default=0)
    corpus.add_argument(
        "--hand-scales",
        type=_floats,
        default=(1.0,),
        metavar="S,S",
        help="hand sizes relative to an average adult's, each 0.85..1.15",
    )
    corpus.add_argument(
        "--tempi",
        type=_floats,
        default=(1.0,),
        metavar="T,T",
        help="tempo factors (2 plays twice as fast)",
    )
    corpus.add_argument("--workers", type=int, default=2, help="processes solving poses")
    corpus.add_argument(
        "--resume",
        action="store_true",
        help="go on with the unfinished corpus an interrupted run left for OUT (same settings)",
    )
    corpus.set_defaults(handler=_corpus)

    detect = commands.add_parser(
        "detect", help="detect 2D hand keypoints in the videos (built-in MediaPipe Hands)"
    )
    detect.add_argument("session")
    detect.add_argument(
        "--model",
        metavar="ONNX",
        help="a hand keypoint model of your own (default: the built-in MediaPipe Hands)",
    )
    detect.add_argument("--detector", metavar="ONNX", help="whole-frame detector for crop models")
    detect.add_argument("--cameras", metavar="A,B", help="cameras to detect in (default: all)")
    detect.add_argument("--device", help="cpu, cuda or cuda:N (default: CUDA when available)")
    detect.set_defaults(handler=_detect)

    keypoints = commands.add_parser(
        "import-keypoints", help="import 2D hand keypoints computed by another tool"
    )
    keypoints.add_argument("session")
    keypoints.add_argument("format", help="mediapipe, openpose, wholebody (vitpose), array (hamer)")
    keypoints.add_argument(
        "sources",
        nargs="+",
        metavar="CAMERA=PATH",
        help="each camera's file (an OpenPose camera: its folder)",
    )
    keypoints.add_argument(
        "--swap-hands",
        action="store_true",
        help="the tool's left and right are the other way round",
    )
    keypoints.set_defaults(handler=_import_keypoints)

    piece = commands.add_parser(
        "import-piece", help="make a session of a FürElise dataset piece (motion.pkl, midi.mid)"
    )
    piece.add_argument("piece", help="the piece's folder")
    piece.add_argument("out", help="the session folder to create (new or empty)")
    piece.set_defaults(handler=_import_piece)

    process = commands.add_parser("process", help="run pipeline stages headless")
    process.add_argument(
        "session",
        nargs="+",
        help="the session folder; several make a batch, which goes on past a "
        "session it cannot process and exits 2 at the end if there was one",
    )
    process.add_argument(
        "--stages",
        default=",".join(STAGES.names),
        help="comma-separated stages to run, in pipeline order: "
        + "; ".join(f"{stage.name} ({stage.summary})" for stage in STAGES),
    )
    process.add_argument(
        "--status",
        action="store_true",
        help="run nothing: print each stage's result as fresh, stale (its inputs or settings "
        "changed) or missing",
    )
    process.add_argument(
        "--keep-sync",
        action="store_true",
        help="triangulate with the session's offsets even where sync could not "
        "trust them (otherwise process stops before triangulation)",
    )
    process.add_argument(
        "--force", action="store_true", help="run the stages even when their results are up to date"
    )
    process.add_argument(
        "--units",
        choices=("mm", "cm", "m"),
        help="the calibration's length unit, saved in session.json (without it: the session's, "
        "the calibration file's, or inferred from the hands' size)",
    )
    process.set_defaults(handler=_process)

    synthesize = commands.add_parser(
        "synthesize", help="make hand motion for a score: a synthesis result folder"
    )
    synthesize.add_argument("score", help="MIDI, MusicXML (.musicxml, .xml, .mxl) or .mscx file")
    synthesize.add_argument("out", help="the result folder to write (new, empty or a result)")
    synthesize.add_argument("--method", required=True, choices=("retrieval", "diffusion", "both"))
    synthesize.add_argument(
        "--start", type=float, default=0.0, metavar="S", help="section start (s)"
    )
    synthesize.add_argument(
        "--seconds", type=float, default=None, metavar="S", help="section length (s; to the end)"
    )
    synthesize.add_argument("--seed", type=int, default=0)
    synthesize.add_argument(
        "--data",
        metavar="STORE",
        help="motion store, or a dataset folder whose store is built once into the cache "
        "(default: the store in resources/motion_store)",
    )
    synthesize.add_argument(
        "--checkpoint",
        metavar="CKPT",
        help="diffusion prior checkpoint (default: resources/diffusion_prior.pt)",
    )
    synthesize.add_argument(
        "--steps", type=int, default=None, metavar="N", help="DDIM steps of diffusion sampling"
    )
    synthesize.set_defaults(handler=_synthesize)

    train = commands.add_parser(
        "train-prior", help="train the diffusion prior (resumes from OUT/checkpoint.pt)"
    )
    train.add_argument("data", nargs="+", help="motion stores or FürElise-layout dataset folders")
    train.add_argument("out", help="the training folder (checkpoint.pt, losses.csv)")
    train.add_argument("--steps", type=int, default=2000, help="optimisation steps in all")
    train.add_argument("--batch", type=int, default=32, help="windows per step")
    train.add_argument("--lr", type=float, default=1e-3, help="learning rate")
    train.add_argument("--seed", type=int, default=0)
    train.add_argument(
        "--minutes", type=float, default=None, help="stop (saving) after this wall-clock time"
    )
    train.add_argument(
        "--threads", type=int, default=2, help="CPU threads torch may use (default 2)"
    )
    train.set_defaults(handler=_train_prior)

    store = commands.add_parser(
        "motion-store", help="build the motion store of a dataset folder (for synthesize --data)"
    )
    store.add_argument("data", help="a folder in the FürElise dataset layout")
    store.add_argument("out", help="the store folder to write (new, empty or a store)")
    store.set_defaults(handler=_motion_store)

    evaluate = commands.add_parser("evaluate", help="print the quality figures")
    evaluate.add_argument("session", help="a capture session or a synthesis result folder")
    evaluate.add_argument(
        "--json",
        action="store_true",
        help="one JSON object on stdout (without: a table for people)",
    )
    evaluate.add_argument(
        "--pianist",
        action="store_true",
        help="synthesis results: also the distance to the virtual pianist's motion of the score "
        "(it plays the score first, as the corpus mode does)",
    )
    evaluate.set_defaults(handler=_evaluate)
    return parser


def _open(args: argparse.Namespace) -> int:
    from app.application import run_application

    return run_application(args.session, screenshot=args.screenshot)


def _open_empty(_args: argparse.Namespace) -> int:
    from app.application import run_application

    return run_application(None)


def _size(text: str) -> tuple[int, int]:
    try:
        width, height = (int(part) for part in text.lower().split("x"))
    except ValueError:
        message = f"expected WIDTHxHEIGHT such as 640x360, got {text!r}"
        raise argparse.ArgumentTypeError(message) from None
    return width, height


def _floats(text: str) -> tuple[float, ...]:
    try:
        values = tuple(float(part) for part in text.split(","))
    except ValueError:
        message = f"expected numbers separated by commas, got {text!r}"
        raise argparse.ArgumentTypeError(message) from None
    return values


def _corpus(args: argparse.Namespace) -> int:
    from pipeline.core.progress import Progress
    from pipeline.synthetic.corpus import (
        bach_chorales,
        exercise_scores,
        score_from_midi,
        write_corpus,
    )

    if not (args.midi or args.exercises or args.chorales):
        raise InputError(args.out, "nothing to play: give --midi FILE, --exercises or --chorales N")
    sources = [score_from_midi(path) for path in args.midi]
    if args.exercises:
        sources += exercise_scores(args.minutes or 60.0, seed=args.seed)
    if args.chorales:
        sources += bach_chorales(args.chorales)
    report = write_corpus(
        args.out,
        sources,
        seed=args.seed,
        hand_scales=args.hand_scales,
        tempi=args.tempi,
        max_minutes=args.minutes,
        workers=args.workers,
        progress=Progress(_StderrProgress("corpus", step=0.02)),
        resume=args.resume,
        note=lambda line: print(f"main.py corpus: {line}", file=sys.stderr),
    )
    for warning in report.warnings:
        print(f"main.py corpus: {warning}", file=sys.stderr)
    for piece in report.pieces:
        f1 = "n/a" if piece.f1 is None else f"{piece.f1:.3f}"
        print(
            f"corpus: {piece.piece_id} {piece.name}: {piece.seconds:.0f} s, {piece.notes} notes, "
            f"key-press F1 {f1}",
            file=sys.stderr,
        )
    if report.resumed:
        print(
            f"main.py corpus: {report.resumed} of the pieces were written by the earlier run",
            file=sys.stderr,
        )
    print(
        f"main.py corpus: wrote {len(report.pieces)} pieces, {report.motion_s / 60:.1f} min of "
        f"motion in {report.wall_s / 60:.1f} min ({report.realtime_factor:.1f}x real time) to "
        f"{args.out}",
        file=sys.stderr,
    )
    return EXIT_OK


def _detect(args: argparse.Namespace) -> int:
    from pipeline.core.progress import Progress
    from pipeline.data.capture import load_capture
    from pipeline.data.detector_sources import BUILTIN, model_source
    from pipeline.reconstruction.detect import run_detection

    capture = load_capture(args.session)
    cameras = None if args.cameras is None else [c.strip() for c in args.cameras.split(",")]
    arrays = run_detection(
        capture,
        args.model,
        detector_path=args.detector,
        cameras=cameras,
        device=args.device,
        progress=Progress(_StderrProgress("detect")),
    )
    source = BUILTIN if args.model is None else model_source(args.model)
    return _write_keypoints(capture, arrays, "detected", source)


def _import_keypoints(args: argparse.Namespace) -> int:
    from pipeline.data.capture import load_capture
    from pipeline.data.detector_sources import imported_source
    from pipeline.reconstruction.keypoint_import import import_capture_keypoints

    capture = load_capture(args.session)
    sources = {}
    for item in args.sources:
        camera, _, path = item.partition("=")
        if not path:
            raise InputError(None, f"expected CAMERA=PATH, got {item!r}")
        sources[camera] = path
    arrays = import_capture_keypoints(
        capture, sources, args.format, swap_handedness=args.swap_hands or None
    )
    return _write_keypoints(capture, arrays, "imported", imported_source(args.format))


def _write_keypoints(capture, arrays, verb: str, source: str) -> int:
    """Merge ``arrays`` into the session's keypoints2d.npz (other cameras kept), name it and
    record ``source`` as what made them, holding the session's write lock (the session read
    again under it)."""
    from pipeline.data.detector_sources import record_detectors
    from pipeline.data.keypoints2d import merge_keypoints2d, name_keypoints2d
    from pipeline.data.session import load_session
    from pipeline.data.session_lock import session_lock

    holder = "main.py detect" if verb == "detected" else "main.py import-keypoints"
    with session_lock(capture.session.root, holder):
        session = load_session(capture.session.root)
        target = merge_keypoints2d(session, arrays)
        name_keypoints2d(session.root, target.name)
        record_detectors(session.root, dict.fromkeys(arrays, source))
    frames = sum(len(arrays[camera][0]) for camera in arrays)
    print(
        f"main.py: {verb} keypoints of {len(arrays)} cameras ({frames} frames) into {target}",
        file=sys.stderr,
    )
    return EXIT_OK


def _import_piece(args: argparse.Namespace) -> int:
    from pipeline.synthetic.piece_import import session_from_piece

    folder = session_from_piece(args.piece, args.out)
    print(
        f"main.py import-piece: wrote {folder}; open it with: python main.py open {folder}",
        file=sys.stderr,
    )
    return EXIT_OK


def _demo(args: argparse.Namespace) -> int:
    from pipeline.core.progress import Progress
    from pipeline.synthetic.demo import DEFAULT_DETECTIONS, DemoOptions, write_demo_session

    options = DemoOptions(
        piece=args.piece,
        seconds=args.seconds,
        seed=args.seed,
        cameras=args.cameras,
        size=args.size,
        noise_px=args.noise_px,
        miss_rate=args.miss_rate,
        outlier_rate=args.outlier_rate,
        detections=args.detections or DEFAULT_DETECTIONS,
        detect=args.detect,
        video=not args.no_video,
        world=args.world,
    )
    options.check()  # --detect with --no-video is refused before anything is computed
    make_renderer = None
    if options.video:
        from app.offscreen import CameraViewRenderer

        make_renderer = CameraViewRenderer
    report = write_demo_session(
        args.out, options, make_renderer=make_renderer, progress=Progress(_StderrProgress("demo"))
    )
    for warning in report.warnings:
        print(f"main.py demo: {args.piece}: {warning}", file=sys.stderr)
    f1 = "n/a" if report.f1_ground_truth is None else f"{report.f1_ground_truth:.4f}"
    print(
        f"main.py demo: wrote {report.folder} ({report.notes} notes, {report.frames} frames, "
        f"key-press F1 of the true motion {f1})",
        file=sys.stderr,
    )
    return EXIT_OK


class _StderrProgress:
    """Progress on stderr: a line every few per cent (or a live line on a terminal)."""

    def __init__(self, command: str, step: float = 0.05) -> None:
        self.command, self.step, self.next = command, step, 0.0
        self.live = sys.stderr.isatty()

    def __call__(self, fraction: float, message: str) -> None:
        if self.live:
            print(f"\r{self.command}: {fraction:4.0%} {message:<50}", end="", file=sys.stderr)
            if fraction >= 1.0:
                print(file=sys.stderr)
        elif fraction >= self.next:
            print(f"{self.command}: {fraction:4.0%} {message}", file=sys.stderr)
            self.next = fraction + self.step


def _synthesize(args: argparse.Namespace) -> int:
    from pipeline.core.progress import Progress
    from pipeline.synthesis.prior import DEFAULT_STEPS
    from pipeline.synthesis.synthesize import resolve_store, synthesize

    def note(line: str) -> None:
        print(f"main.py synthesize: {line}", file=sys.stderr)

    if args.steps is not None and args.steps < 1:
        raise InputError(None, "--steps must be at least 1")
    store = checkpoint = None
    if args.method in ("retrieval", "both"):
        store = resolve_store(
            args.data, progress=Progress(_StderrProgress("motion-store", step=0.1)), note=note
        )
    if args.method in ("diffusion", "both"):
        from pipeline.synthesis.checkpoint import DEFAULT_CHECKPOINT, load_checkpoint

        checkpoint = load_checkpoint(args.checkpoint or DEFAULT_CHECKPOINT)
    report = synthesize(
        args.score,
        args.out,
        store=store,
        checkpoint=checkpoint,
        method=args.method,
        start_s=args.start,
        seconds=args.seconds,
        seed=args.seed,
        diffusion_steps=args.steps or DEFAULT_STEPS,
        progress=Progress(_StderrProgress("synthesize", step=0.25)),
    )
    for warning in report.section.warnings:
        note(warning)
    found, generated = report.retrieval, report.diffusion
    made = []
    if found is not None:
        made.append(
            f"retrieval from {len(found.clips)} clip{'s' * (len(found.clips) != 1)} of "
            f"{store.hours * 60:.1f} min of motion (mean window distance "
            f"{float(found.result.distance.mean()):.1f}; search {found.search_s:.2f} s)"
        )
    if generated is not None:
        made.append(
            f"diffusion in {generated.windows} windows, {generated.steps} DDIM steps on "
            f"{generated.device} ({generated.sample_s:.1f} s; hand fit {generated.fit_s:.1f} s, "
            f"{generated.fit.residual_mm:.1f} mm from the samples)"
        )
    note(f"wrote {report.folder}: {report.frames} frames; " + "; ".join(made))
    return EXIT_OK


def _motion_store(args: argparse.Namespace) -> int:
    from pipeline.core.progress import Progress
    from pipeline.synthesis.store import build_store

    store = build_store(args.data, args.out, progress=Progress(_StderrProgress("motion-store")))
    print(
        f"main.py motion-store: wrote {store.folder}: {len(store.pieces)} pieces, "
        f"{store.hours * 60:.1f} min of motion",
        file=sys.stderr,
    )
    return EXIT_OK


def _train_prior(args: argparse.Namespace) -> int:
    import torch

    from pipeline.core.progress import Progress
    from pipeline.synthesis.synthesize import resolve_store
    from pipeline.synthesis.training import TrainOptions, train_prior

    def note(line: str) -> None:
        print(f"main.py train-prior: {line}", file=sys.stderr)

    if args.steps < 1 or args.batch < 1 or args.lr <= 0 or args.threads < 1:
        raise InputError(None, "--steps, --batch, --lr and --threads must be positive")
    torch.set_num_threads(args.threads)
    store_progress = Progress(_StderrProgress("motion-store", step=0.1))
    stores = [resolve_store(data, progress=store_progress, note=note) for data in args.data]
    options = TrainOptions(
        steps=args.steps, batch=args.batch, learning_rate=args.lr, seed=args.seed
    )
    report = train_prior(
        stores,
        args.out,
        options=options,
        minutes=args.minutes,
        progress=Progress(_StderrProgress("train-prior", step=0.02)),
        note=note,
    )
    val = "n/a" if report.val_loss is None else f"{report.val_loss:.4f}"
    note(
        f"wrote {report.folder}: step {report.step} (from {report.resumed_from}), "
        f"{report.parameters:,} parameters, train loss {report.train_loss:.4f}, "
        f"validation loss {val}, {report.seconds / 60:.1f} min in all"
    )
    return EXIT_OK


def _evaluate(args: argparse.Namespace) -> int:
    import json

    from pipeline.synthesis_eval import is_synthesis_result

    if is_synthesis_result(args.session):
        from pipeline.core.progress import Progress
        from pipeline.synthesis_eval import evaluate_synthesis
        from pipeline.synthesis_eval import report_lines as synthesis_lines

        progress = Progress(_StderrProgress("evaluate", step=0.25))
        report = evaluate_synthesis(args.session, pianist=args.pianist, progress=progress)
        print(json.dumps(report, indent=2) if args.json else "\n".join(synthesis_lines(report)))
        return EXIT_OK
    from pipeline.data.detector_sources import detectors_line
    from pipeline.data.session import load_session
    from pipeline.reconstruction.evaluation import (
        evaluate_session,
        hand_identity_lines,
        hand_identity_report,
        registration_lines,
        registration_report,
        report_lines,
    )

    report = evaluate_session(args.session)
    if args.json:
        print(json.dumps(report, indent=2))
    else:
        lines = report_lines(report) + registration_lines(registration_report(args.session))
        lines += hand_identity_lines(hand_identity_report(args.session))
        lines.append(detectors_line(load_session(args.session)))
        print("\n".join(lines))
    return EXIT_OK


def _process(args: argparse.Namespace) -> int:
    from pipeline.core.progress import Progress
    from pipeline.process import describe, parse_stages, process_session

    stages = parse_stages(args.stages)
    if args.status:
        return _process_status(args.session)
    batch = len(args.session) > 1
    failed = []
    for path in args.session:
        name = f"process {path}" if batch else "process"

        def report(outcome, name=name) -> None:
            for line in describe([outcome]):
                print(f"{name}: {line}", file=sys.stderr)

        try:
            process_session(
                path,
                stages,
                force=args.force,
                keep_sync=args.keep_sync,
                progress=Progress(_StderrProgress(name, step=0.1)),
                report=report,
                units=args.units,
            )
        except InputError as error:
            if not batch:
                raise
            _print_error("process", error)
            failed.append(path)
        except Exception as error:  # a bug in one session's processing: the batch goes on
            if not batch:
                raise
            if isinstance(error, OSError):
                _report_os_error("process", error)
            else:
                _report_bug("process", error)
            failed.append(path)
    if batch:
        done = len(args.session) - len(failed)
        tail = f"; not processed: {', '.join(failed)}" if failed else ""
        print(
            f"main.py process: {done} of {len(args.session)} sessions processed{tail}",
            file=sys.stderr,
        )
    return EXIT_BAD_INPUT if failed else EXIT_OK


def _process_status(sessions: list[str]) -> int:
    """The staleness report on stdout: ``SESSION: stage status`` per stage (the session's name
    alone for one session)."""
    from pipeline.data.capture import load_capture
    from pipeline.process import status_lines

    for path in sessions:
        capture = load_capture(path)
        prefix = f"{path}: " if len(sessions) > 1 else ""
        for line in status_lines(capture):
            print(prefix + line)
    return EXIT_OK


def _print_error(command: str, error: InputError) -> None:
    """One line per problem (an unsynced session has one per camera)."""
    for line in str(error).splitlines():
        print(f"main.py {command}: {line}", file=sys.stderr)


def _report_bug(command: str, error: BaseException) -> Path:
    """One line for an error that is not the input's fault; the traceback goes to a log file."""
    log = _crash_log(error)
    text = " ".join(f"{type(error).__name__}: {error}".split())
    if len(text) > 200:
        text = text[:197] + "..."
    print(
        f"main.py {command}: unexpected error ({text}); this is a bug: the details are in {log}",
        file=sys.stderr,
    )
    return log


def _crash_log(error: BaseException) -> Path:
    """Write the traceback, the command line and the versions to a new log file."""
    import os
    import platform
    import tempfile
    import time
    import traceback

    state = os.environ.get("XDG_STATE_HOME") or os.path.join(
        os.path.expanduser("~"), ".local", "state"
    )
    text = "".join(traceback.format_exception(error))
    text = (
        f"main.py {' '.join(sys.argv[1:])}\nPython {platform.python_version()} on "
        f"{platform.platform()}\n\n{text}"
    )
    name = f"error-{time.strftime('%Y%m%d-%H%M%S')}-{os.getpid()}.log"
    for folder in (Path(state) / "furelise-studio" / "logs", Path(tempfile.gettempdir())):
        try:
            folder.mkdir(parents=True, exist_ok=True)
            (folder / name).write_text(text, encoding="utf-8")
            return folder / name
        except OSError:
            continue
    return Path(name)


def main(argv: Sequence[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    handler = getattr(args, "handler", _open_empty)
    command = args.command or "open"
    # numpy's RuntimeWarnings (an empty slice's mean, an overflow) are several lines each on
    # stderr about values the stages handle; the user sees the stages' own lines instead.
    warnings.simplefilter("ignore", RuntimeWarning)
    try:
        return handler(args)
    except InputError as error:
        _print_error(command, error)
        return EXIT_BAD_INPUT
    except KeyboardInterrupt:
        print("main.py: interrupted", file=sys.stderr)
        return 130
    except BrokenPipeError:
        return _quiet_broken_pipe()
    except OSError as error:
        return _report_os_error(command, error)
    except Exception as error:  # a bug: one line and a log, never a traceback at the user
        _report_bug(command, error)
        return EXIT_BUG


def _report_os_error(command: str, error: OSError) -> int:
    """A file the system refused (read-only, disk full, gone) is the environment's problem: one
    line naming it, exit 2; an OSError about no file is a bug."""
    if error.filename is None:
        _report_bug(command, error)
        return EXIT_BUG
    print(f"main.py {command}: {error.filename}: {error.strerror or error}", file=sys.stderr)
    return EXIT_BAD_INPUT


def _quiet_broken_pipe() -> int:
    """The reader of stdout went away (``| head``): stop without a word."""
    import contextlib
    import os

    with contextlib.suppress(OSError):
        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
    return EXIT_BROKEN_PIPE


if __name__ == "__main__":
    sys.exit(main())
