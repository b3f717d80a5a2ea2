"""``mvdhpe bench ...``: the benchmark commands (figures, not unit tests); they parse and call."""

from __future__ import annotations

import argparse
from pathlib import Path

from ..cli_args import ASSOCIATIONS_FILE, parse_sizes, seed_arg
from ..io.atomic import dumps_json


def _cmd_bench_reconstruction(args: argparse.Namespace) -> int:
    from .reconstruction import bench_reconstruction, bench_reconstruction_shelf

    if not args.dataset:
        out = bench_reconstruction(args.preset, args.frames, args.size, args.seed, args.mocap, args.session,
                                   args.labels, args.mode, args.pictorial)  # fmt: skip
        print(dumps_json(out) if args.json else
              f"{out['preset']}: PCP {out['pcp.average']:.1f} %, MPJPE {out['mpjpe_mm']:.1f} mm with estimated "
              f"cameras; PCP {out['gt_cameras.pcp.average']:.1f} %, MPJPE {out['gt_cameras.mpjpe_mm']:.1f} mm "
              "with the true ones")  # fmt: skip
        return 0
    out = bench_reconstruction_shelf(args.dataset, estimated=True, seed=args.seed, pictorial=args.pictorial)
    per_actor = ", ".join(f"actor {int(k) + 1} {v:.1f}" for k, v in out["pcp.per_actor"].items())
    print(dumps_json(out) if args.json else f"Shelf PCP {out['pcp.average']:.1f} % ({per_actor}), "
          f"MPJPE {out['mpjpe_mm']:.1f} mm, {out['speed.reconstruct_fps']:.0f} frames/s with the true cameras; "
          f"PCP {out['estimated_cameras.pcp.average']:.1f} %, MPJPE {out['estimated_cameras.mpjpe_mm']:.1f} mm "
          "with estimated ones (similarity-aligned)")  # fmt: skip
    return 0


def _cmd_bench_sweep(args: argparse.Namespace) -> int:
    from .sweep import run_sweep, sweep_markdown

    cells = run_sweep(args.out, args.grid, tuple(p for p in args.presets.split(",") if p), args.mocap)
    print(sweep_markdown(cells), end="")
    return 0


def _cmd_bench_stature(args: argparse.Namespace) -> int:
    from ..cli_args import parse_ints
    from .stature import run_stature_bench, stature_markdown

    presets = tuple(p for p in args.presets.split(",") if p)
    rows = run_stature_bench(args.out, presets, parse_ints(args.seeds, "--seeds", lowest=0), args.frames)
    print(stature_markdown(rows), end="")
    return 0


def _cmd_bench(args: argparse.Namespace) -> int:
    from .association import bench_association, bench_association_shelf

    if args.dataset:
        out = bench_association_shelf(args.dataset)
        print(dumps_json(out) if args.json else f"Shelf, geometric association with the true cameras: "
              f"F1 {out['matching.f1']:.3f} (precision {out['matching.precision']:.3f}, "
              f"recall {out['matching.recall']:.3f}), {out['speed.associate_fps']:.0f} frames/s")  # fmt: skip
        return 0
    out = bench_association(args.preset, args.frames, args.size, args.seed, args.mocap, args.session,
                            args.calibration, args.embedding, args.chain)  # fmt: skip
    if args.json:
        print(dumps_json(out))
        return 0
    print(f"association on {out['preset']}: {out['frames']} frames, {out['cameras']} cameras")
    columns = [("3D descriptor", ""), ("RGB baseline", "rgb.")]
    optional = (("MobileNetV2", "embedding."), ("3D + MobileNetV2", "3d+embedding."), ("geometric", "geometric."),
                ("3D + position", "3d+position."), ("3D -> calibrated", "chain."),
                ("RGB -> calibrated", "rgb.chain."))  # fmt: skip
    columns += [(name, prefix) for name, prefix in optional if prefix + "matching.f1" in out]
    print(f"  {'':24s}" + "".join(f" {name:>16s}" for name, _ in columns))
    for key in ("matching.precision", "matching.recall", "matching.f1", "tracking.id_switches", "speed.associate_fps"):
        print(f"  {key:24s}" + "".join(f" {out[prefix + key]:16.3f}" for _, prefix in columns))
    return 0


def _cmd_bench_calibration(args: argparse.Namespace) -> int:
    from .calibration import bench_calibration, bench_calibration_shelf, table1_markdown

    if args.dataset:
        out = bench_calibration_shelf(args.dataset, args.seed)
        rot, pos = out["camera.similarity.rotation_deg_mean"], out["camera.similarity.position_mm_mean"]
        print(dumps_json(out) if args.json else f"Shelf, RGB-only from grouped OpenPose detections: "
              f"rotation {rot:.2f} deg, position {pos:.0f} mm (similarity-aligned)")  # fmt: skip
        return 0
    out = bench_calibration(args.preset, args.frames, args.size, args.seed, args.mocap, args.session, args.labels)
    if args.json:
        print(dumps_json(out))
    else:
        print(table1_markdown({out["preset"]: out}), end="")
    return 0


def _cmd_bench_table1(args: argparse.Namespace) -> int:
    from ..io.atomic import write_text
    from .calibration import TABLE1_PRESETS, bench_calibration, table1_markdown

    results = {}
    for preset in TABLE1_PRESETS:
        root = Path(args.sessions) / preset if args.sessions else None
        labels = root / ASSOCIATIONS_FILE if root is not None and (root / ASSOCIATIONS_FILE).is_file() else None
        session = str(root) if root is not None and root.is_dir() else None
        results[preset] = bench_calibration(preset, args.frames, args.size, args.seed, args.mocap, session,
                                            str(labels) if labels else None)  # fmt: skip
    out = Path(args.out)
    md = table1_markdown(results)
    write_text(out / "table1.md", md)
    write_text(out / "table1.json", dumps_json(results))
    print(md, end="")
    print(f"written: {out.resolve() / 'table1.md'}, {out.resolve() / 'table1.json'}")
    return 0


def _write_tables(out_dir: str, name: str, md: str, results: dict) -> None:
    from ..io.atomic import write_text

    out = Path(out_dir)
    write_text(out / f"{name}.json", dumps_json(results))
    write_text(out / f"{name}.md", md)  # last: its presence says the tables are complete
    print(md, end="")
    print(f"written: {out.resolve() / (name + '.md')}, {out.resolve() / (name + '.json')}")


def _reuse(folder: str | None, preset: str) -> tuple[str | None, str | None]:
    """(session, labels) paths under ``folder/preset`` when they exist."""
    root = Path(folder) / preset if folder else None
    if root is None or not root.is_dir():
        return None, None
    return str(root), str(root / ASSOCIATIONS_FILE) if (root / ASSOCIATIONS_FILE).is_file() else None


def _cmd_bench_table2(args: argparse.Namespace) -> int:
    from .tables import TABLE2_PRESETS, bench_table, pcp_markdown, table2_rows

    results, md = {}, []
    for preset in TABLE2_PRESETS:
        session, labels = _reuse(args.sessions, preset)
        results[preset] = bench_table(preset, lambda s: table2_rows(args.seed), args.frames, args.size, args.seed,
                                      args.mocap, session, labels)  # fmt: skip
        md.append(pcp_markdown(f"{preset} ({results[preset]['cameras']} cameras, {results[preset]['frames']} frames)",
                               results[preset]["rows"]))  # fmt: skip
    _write_tables(args.out, "table2", "\n".join(md), results)
    return 0


def _cmd_bench_table3(args: argparse.Namespace) -> int:
    from .tables import bench_table, pcp_markdown, table3_rows

    session, labels = (args.session, args.labels) if args.session else _reuse(args.sessions, "classroom")
    res = bench_table("classroom", lambda s: table3_rows(len(s.cameras), args.seed), args.frames, args.size,
                      args.seed, args.mocap, session, labels)  # fmt: skip
    md = pcp_markdown(f"classroom ablations ({res['cameras']} cameras, {res['frames']} frames)", res["rows"])
    _write_tables(args.out, "table3", md, {"classroom": res})
    return 0


def _cmd_bench_subsets(args: argparse.Namespace) -> int:
    from ..reconstruction.smoothing import SAVGOL_WINDOW_S
    from .tables import CAUSAL_GAP, OFFLINE_GAP, bench_table, pcp_markdown, subset_rows, subset_summaries

    def rows(s):
        return subset_rows(len(s.cameras), args.cameras, args.seed, "true" if args.true_cameras else None)

    res = bench_table(args.preset, rows, args.frames, args.size, args.seed, args.mocap, args.session, None)
    res["summary"] = both = subset_summaries(res["rows"])
    which = "true" if args.true_cameras else "estimated"
    md = pcp_markdown(f"{args.preset}, every set of {args.cameras} of its {res['cameras']} cameras "
                      f"({res['frames']} frames, {which} cameras)", res["rows"])  # fmt: skip
    sm = both["per_frame"]
    md += (f"\nOver the {sm['rows']} sets: PCP mean {sm['pcp.mean']:.1f} % (min {sm['pcp.min']:.1f}, max "
           f"{sm['pcp.max']:.1f}), MPJPE mean {sm['mpjpe_mm.mean']:.0f} mm (min {sm['mpjpe_mm.min']:.0f}, max "
           f"{sm['mpjpe_mm.max']:.0f}); cameras off by 1 degree or 100 mm or more: {sm['calibration_wrong']}, "
           f"{sm['calibration_silently_wrong']} of them with every self-check ok; {sm['calibration_failed']} "
           "calibrations failed their self-checks (mvdhpe run would stop there); every true joint inside a set "
           f"camera's picture placed exactly would score PCP {sm['pcp.in_view.mean']:.1f} % on average (min "
           f"{sm['pcp.in_view.min']:.1f}): what the fields of view allow\n")  # fmt: skip
    cau = both["causal"]
    md += (f"\nCausal (rows marked so: a joint one view sees takes the depth of its last position, at most "
           f"{CAUSAL_GAP} frames before, that two views placed, then each frame's people solved from their views, "
           f"bone lengths and the two frames before (the skeleton fit's causal form), and a joint that no view "
           f"placed keeps its offset from the trunk of the last frame, at most {CAUSAL_GAP} before, that placed it): "
           f"PCP mean "
           f"{cau['pcp.mean']:.1f} % (min {cau['pcp.min']:.1f}, max {cau['pcp.max']:.1f}), MPJPE mean "
           f"{cau['mpjpe_mm.mean']:.0f} mm\n")  # fmt: skip
    off = both["offline"]
    md += (f"\nOffline (rows marked so: a joint one view sees takes the depth of its track between frames at "
           f"most {OFFLINE_GAP} apart that two views placed, each person solved over the frames (skeleton fit), "
           f"joints missing at most {OFFLINE_GAP} frames interpolated, and the tracks smoothed over "
           f"{SAVGOL_WINDOW_S:g} s): PCP mean {off['pcp.mean']:.1f} % "
           f"(min {off['pcp.min']:.1f}, max {off['pcp.max']:.1f}), MPJPE {off['mpjpe_mm.mean']:.0f} mm\n")  # fmt: skip
    name = f"{args.preset}-{args.cameras}-cameras" + ("-true" if args.true_cameras else "")
    _write_tables(args.out, name, md, {args.preset: res})
    return 0


def _cmd_bench_detector(args: argparse.Namespace) -> int:
    from .detection import SPEED_RESOLUTIONS, SPEED_SIZES, bench_detector

    out = bench_detector(args.images, args.repeats, args.model, args.backend)
    if args.json:
        print(dumps_json(out))
        return 0
    print(f"{args.backend}, ms per image ({out['images']} images, {args.repeats} repeats)")
    passes = ("detect", "detect+refine") if args.backend == "movenet" else ("detect",)
    cols = [f"{w}x{h}{' +refine' if p != 'detect' else ''}" for w, h in SPEED_RESOLUTIONS for p in passes]
    print(f"  {'input size':>10s} " + " ".join(f"{c:>17s}" for c in cols))
    for size in SPEED_SIZES if args.backend == "movenet" else (640,):
        cells = [out[f"{args.backend}.{size}.{w}x{h}.{p}_ms"] for w, h in SPEED_RESOLUTIONS for p in passes]
        print(f"  {size:>10d} " + " ".join(f"{c:17.1f}" for c in cells))
    return 0


def _cmd_bench_panoptic(args: argparse.Namespace) -> int:
    from .detection import bench_panoptic_demo

    sizes = parse_sizes(args.input_size) if args.input_size else ()
    out = bench_panoptic_demo(args.dataset, args.out, sizes, args.refine, args.seed, args.model, args.backend)
    if args.json:
        print(dumps_json(out))
        return 0
    print(f"Panoptic demo, {out['cameras']} cameras x {out['frames']} frames, {out['detection.people']} people "
          f"detected: rotation {out['camera.rotation_deg_mean']:.2f} deg, position "
          f"{out['camera.position_mm_mean']:.0f} mm (similarity-aligned), scale ratio {out['camera.scale_ratio']:.3f}; "
          f"{out['poses.person_frames']} 3D person-frames, median reprojection "
          f"{out['poses.reprojection_px_median']:.1f} px" + (f"; overlays in {Path(args.out) / 'overlays'}"
                                                             if args.out else ""))  # fmt: skip
    return 0


def _cmd_bench_scale(args: argparse.Namespace) -> int:
    from ..cli_args import parse_ints
    from .scale import bench_scale, scale_markdown

    res = bench_scale(args.out, parse_ints(args.frames, "--frames"), parse_ints(args.workers, "--workers"),
                      args.preset, args.size, args.seed, args.detect_frames, args.engines.split(","))  # fmt: skip
    print(dumps_json(res) if args.json else scale_markdown(res), end="" if not args.json else "\n")
    print(f"written: {Path(args.out).resolve() / 'scale.md'}, {Path(args.out).resolve() / 'scale.json'}")
    return 0


def _bench_session_args(p: argparse.ArgumentParser) -> None:
    p.add_argument("--preset", default="office", help="simulated preset to score")
    p.add_argument("--session", help="score this existing simulated session instead")
    p.add_argument("--frames", type=int, default=200)
    p.add_argument("--size", default="default", help="default or small")
    p.add_argument("--seed", type=seed_arg, default=0)
    p.add_argument("--mocap", help="folder of BVH files for the simulation")
    p.add_argument("--json", action="store_true", help="print JSON")


def add_bench_parsers(sub) -> None:
    """Add ``bench`` and its benchmarks to the main parser's subcommands."""
    bench = sub.add_parser("bench", help="benchmarks that print figures")
    bench_sub = bench.add_subparsers(dest="benchmark", required=True)
    assoc = bench_sub.add_parser("association", help="cross-view matching and tracking against true identities")
    _bench_session_args(assoc)
    assoc.add_argument("--dataset", metavar="SHELF", help="the Shelf folder: geometric association with its cameras")
    assoc.add_argument("--calibration", help="also score the geometric association with these cameras")
    assoc.add_argument("--embedding", action="store_true",
                       help="also score the MobileNetV2 embedding, alone and with the 3D descriptor "
                       "(needs: pip install 'mvdhpe[embedding]')")  # fmt: skip
    assoc.add_argument("--chain", action="store_true",
                       help="also calibrate from the 3D and RGB labels and score the geometric association "
                       "with those cameras, as mvdhpe run does")  # fmt: skip
    assoc.set_defaults(func=_cmd_bench)

    cal = bench_sub.add_parser("calibration", help="camera errors of every Table-1 method on one simulated preset")
    _bench_session_args(cal)
    cal.add_argument("--labels", help="association labels of --session (default: associate now)")
    cal.add_argument("--dataset", metavar="SHELF", help="the Shelf folder: RGB-only calibration of its five cameras")
    cal.set_defaults(func=_cmd_bench_calibration)

    sw = bench_sub.add_parser("calibration-sweep", help="calibration success, flagged and silent failures over "
                              "presets, seeds and lengths (simulated; markdown + JSON, resumable)")  # fmt: skip
    sw.add_argument("--grid", default="small", choices=["small", "default", "rgb"],
                    help="small: 4 presets x 5 seeds x 30/60/150/300 frames at 320x180; default: 2 seeds x 60/150 "
                    "at 1280x720; rgb: the colour-only route, 2 seeds x 60/150 at 320x180")  # fmt: skip
    sw.add_argument("--presets", default="office,garage,classroom,classroom-v2", help="comma-separated presets")
    sw.add_argument("--out", default="calibration-sweep", help="folder for sweep.md, sweep.json and the sessions")
    sw.add_argument("--mocap", help="CMU motion-capture BVH folder for the people (default: procedural gait)")
    sw.set_defaults(func=_cmd_bench_sweep)

    st = bench_sub.add_parser("stature", help="metric scale of colour-only calibration from the assumed or the "
                              "given stature (simulated, mixed statures)")  # fmt: skip
    st.add_argument("--presets", default="office,garage,classroom,classroom-v2", help="comma-separated presets")
    st.add_argument("--seeds", default="0,1,2", help="comma-separated seeds")
    st.add_argument("--frames", type=int, default=150)
    st.add_argument("--out", default="stature", help="folder for stature.md, stature.json and the sessions")
    st.set_defaults(func=_cmd_bench_stature)

    t1 = bench_sub.add_parser("paper-table1", help="the paper's Table 1 on office, garage and classroom")
    t1.add_argument("--sessions", help="folder with office/, garage/, classroom/ sessions to reuse "
                    "(each may hold associations.json)")  # fmt: skip
    t1.add_argument("--out", default="table1", help="folder for table1.md and table1.json")
    for flag, kw in (("--frames", {"type": int, "default": 200}), ("--size", {"default": "default"}),
                     ("--seed", {"type": int, "default": 0}), ("--mocap", {})):  # fmt: skip
        t1.add_argument(flag, **kw)
    t1.set_defaults(func=_cmd_bench_table1)

    for name, func, what in (("paper-table2", _cmd_bench_table2, "PCP of every method on office, garage, "
                              "classroom and classroom-v2 (the paper's Table 2 and Classroom v2 table)"),
                             ("paper-table3", _cmd_bench_table3, "classroom ablations: reconstruction modes, "
                              "calibration without depth / ICP, 2-5 cameras (the paper's Table 3)")):  # fmt: skip
        tp = bench_sub.add_parser(name, help=what)
        tp.add_argument("--sessions", help="folder with one session per preset (office/, garage/, ...) to reuse; "
                        "each may hold associations.json")  # fmt: skip
        tp.add_argument("--out", default=name.split("-")[1], help="folder for the .md and .json tables")
        for flag, kw in (("--frames", {"type": int, "default": 200}), ("--size", {"default": "default"}),
                         ("--seed", {"type": int, "default": 0}), ("--mocap", {})):  # fmt: skip
            tp.add_argument(flag, **kw)
        if name == "paper-table3":
            tp.add_argument("--session", help="the classroom session to use (instead of --sessions)")
            tp.add_argument("--labels", help="appearance labels of --session (default: associate now)")
        tp.set_defaults(func=func)

    cs = bench_sub.add_parser("camera-subsets", help="PCP of the chain on every pair (or triple) of a preset's "
                              "cameras, each calibrated from its own views")  # fmt: skip
    cs.add_argument("--preset", default="classroom")
    cs.add_argument("--cameras", type=int, default=2, choices=[2, 3, 4, 5], help="cameras per set (default 2)")
    cs.add_argument("--session", help="a session to use instead of simulating the preset")
    cs.add_argument("--out", default="camera-subsets", help="folder for the .md and .json tables")
    cs.add_argument(
        "--true-cameras",
        action="store_true",
        help="reconstruct with the true cameras (no calibration: what the reconstruction alone loses)",
    )
    for flag, kw in (("--frames", {"type": int, "default": 200}), ("--size", {"default": "default"}),
                     ("--seed", {"type": int, "default": 0}), ("--mocap", {})):  # fmt: skip
        cs.add_argument(flag, **kw)
    cs.set_defaults(func=_cmd_bench_subsets)

    rb = bench_sub.add_parser("reconstruction", help="PCP / MPJPE of the chain on a preset, or Shelf's PCP")
    _bench_session_args(rb)
    rb.add_argument("--labels", help="appearance labels of --session for calibration (default: associate now)")
    rb.add_argument("--mode", default="selected", choices=["selected", "all_depth", "naive"])
    rb.add_argument("--pictorial", action="store_true", help="choose body joints by a pictorial-structure score")
    rb.add_argument("--dataset", metavar="SHELF", help="the Shelf folder: PCP with its true and estimated cameras")
    rb.set_defaults(func=_cmd_bench_reconstruction)

    sc = bench_sub.add_parser("scale", help="wall time and peak memory of mvdhpe run over the recording's length "
                              "and the worker count (simulated; markdown + JSON)")  # fmt: skip
    sc.add_argument("--frames", default="300,1000,3000", help="comma-separated recording lengths in frame-sets")
    sc.add_argument("--workers", default="1,2", help="comma-separated worker counts")
    sc.add_argument("--engines", default="local", help="comma-separated: local and / or ray (one Ray run per length, "
                    "with the most workers)")  # fmt: skip
    sc.add_argument("--preset", default="office")
    sc.add_argument("--size", default="small", help="default or small (the simulated image size)")
    sc.add_argument("--seed", type=seed_arg, default=0)
    sc.add_argument(
        "--detect-frames",
        type=int,
        default=0,
        help="also time MoveNet on the colour images of this many frame-sets with each worker count",
    )
    sc.add_argument("--out", default="scale", help="folder for scale.md, scale.json, the sessions and the runs")
    sc.add_argument("--json", action="store_true", help="print JSON")
    sc.set_defaults(func=_cmd_bench_scale)

    dt = bench_sub.add_parser("detector", help="milliseconds per image of the detector at several input sizes")
    dt.add_argument("images", help="an image, a folder of images or one folder per camera")
    dt.add_argument("--repeats", type=int, default=3)
    dt.add_argument("--backend", default="movenet", choices=["movenet", "yolo"])
    dt.add_argument("--model", help="MoveNet MultiPose .tflite (default: the installed bundle)")
    dt.add_argument("--json", action="store_true", help="print JSON")
    dt.set_defaults(func=_cmd_bench_detector)

    pd = bench_sub.add_parser("panoptic-demo", help="the whole RGB-only chain on real Panoptic HD photographs")
    pd.add_argument("--dataset", default="../shared/data/panoptic/demo", help="Panoptic images folder "
                    "(<camera>/<camera>_<frame>.jpg and camera_parameters.json)")  # fmt: skip
    pd.add_argument("--out", help="keep the session, detections and overlay images here")
    pd.add_argument("--backend", default="movenet", choices=["movenet", "yolo"], help="2D detector")
    pd.add_argument("--input-size", help="detector input size(s), comma-separated (default: the back-end's)")
    pd.add_argument("--refine", action="store_true", help="top-down refinement of every person")
    pd.add_argument("--seed", type=seed_arg, default=0)
    pd.add_argument("--model", help="MoveNet MultiPose .tflite (default: the installed bundle)")
    pd.add_argument("--json", action="store_true", help="print JSON")
    pd.set_defaults(func=_cmd_bench_panoptic)
