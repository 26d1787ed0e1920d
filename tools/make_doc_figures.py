"""Regenerate the figures of the docs and the README from the shipped sample session.

Run from the repository root:  .venv/bin/python tools/make_doc_figures.py
The figures are committed (docs/_static/); rerun this when the generator changes.
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
STATIC = ROOT / "docs" / "_static"
SESSION = ROOT / "sample_data" / "digital_speaker"
sys.path.insert(0, str(ROOT))

from facevis.io.scans import scan_to_mesh  # noqa: E402
from facevis.io.session import load_session  # noqa: E402
from facevis.io.video import probe_video, read_video_frames  # noqa: E402
from facevis.render.scans import render_scan_grid  # noqa: E402
from facevis.render.scene import write_png  # noqa: E402


def scans_grid(session):
    """The eight basis scans in one grid (README and docs)."""
    items = [(name, scan_to_mesh(session.read_scan(name))) for name in session.shapes]
    img = render_scan_grid(items, tile_size=(270, 330))
    write_png(img, STATIC / "digital_speaker_scans.png")


def video_frames(session, times=(0.0, 1.17, 2.43, 3.20)):
    """Frames of the frontal video at the paper's Fig. 11 times."""
    fps = probe_video(session.video)["fps"]
    idx = [int(round((t - session.video_start_s) * fps)) for t in times]
    frames = dict(read_video_frames(session.video, idx))
    fig, axes = plt.subplots(1, len(times), figsize=(3.2 * len(times), 2.7), dpi=110)
    for ax, t, k in zip(axes, times, idx):
        ax.imshow(frames[k][40:440, 120:520])
        ax.set_title(f"t = {t:.2f} s (frame {k})", fontsize=9)
        ax.axis("off")
    fig.tight_layout()
    fig.savefig(STATIC / "digital_speaker_video.png")
    plt.close(fig)


def generic_and_marks(session):
    """The generic mesh in (theta, height) beside the feature marks on scan /a/."""
    import pyvista as pv

    g = pv.read(session.generic_mesh)
    contours = json.loads(session.generic_contours.read_text())
    pts = np.asarray(g.points)[:, :2]
    tri = g.regular_faces
    fig, axes = plt.subplots(1, 2, figsize=(11, 6.2), dpi=100)
    ax = axes[0]
    ax.triplot(pts[:, 0], pts[:, 1], tri, lw=0.4, color="0.55")
    for c in contours["contours"].values():
        p = pts[c["nodes"] + ([c["nodes"][0]] if c["closed"] else [])]
        ax.plot(p[:, 0], p[:, 1], "-", lw=1.6, color="tab:red")
    m = np.array([pts[i] for i in contours["markers"].values()])
    ax.plot(m[:, 0], m[:, 1], "o", ms=5, color="black", label="marker nodes")
    ax.plot([], [], "-", color="tab:red", lw=1.6, label="feature contours")
    ax.set_title(f"generic mesh: {g.n_points} nodes, {g.n_cells} triangles, "
                 f"{int((g.point_data['feature_id'] >= 0).sum())} feature nodes", fontsize=10)
    ax.set_xlabel("theta (rad)")
    ax.set_ylabel("height (mm)")
    ax.invert_xaxis()  # the speaker's right on the viewer's left, as in a frontal view
    ax.set_aspect(1 / 90)
    ax.legend(loc="lower right", fontsize=8)

    ax = axes[1]
    scan = session.read_scan("a")
    lg0, lg1 = scan.lg_window
    lt0, lt1 = scan.lt_window
    img = scan.texture[lg0:lg1 + 1, lt0:lt1 + 1].transpose(1, 0, 2)[::-1]
    ax.imshow(img, extent=[scan.theta[lg0], scan.theta[lg1], scan.height[lt0], scan.height[lt1]], aspect=1 / 90)
    marks = json.loads(session.scans["a"].marks.read_text())
    for c in marks["contours"].values():
        p = np.asarray(c)
        ax.plot(p[:, 0], p[:, 1], "-o", ms=2, lw=0.9, color="yellow")
    mk = np.array(list(marks["markers"].values()))
    ax.plot(mk[:, 0], mk[:, 1], "+", ms=8, color="cyan")
    ax.set_xlim(np.pi + 0.9, np.pi - 0.9)
    ax.set_ylim(-92, 98)
    ax.set_title("feature marks on scan /a/ (texture unwrapped, void black)", fontsize=10)
    ax.set_xlabel("theta (rad)")
    fig.tight_layout()
    fig.savefig(STATIC / "generic_mesh.png")
    plt.close(fig)


def _fitted_view(scan, fitted, size=(420, 520)):
    """The fitted mesh, textured with the scan's colour map, its edges drawn, from the front."""
    import pyvista as pv

    from facevis.io.texture import texture_to_image
    from facevis.render.scene import front_camera, plotter, screenshot

    p = plotter(size, multi_samples=None)
    p.set_background((0.74, 0.77, 0.82))
    tex = pv.Texture(texture_to_image(scan.texture))
    tex.interpolate = True
    p.add_mesh(fitted, texture=tex, smooth_shading=True, ambient=0.25)
    p.add_mesh(fitted.extract_all_edges(), color="black", line_width=0.6, opacity=0.5)
    front_camera(p, fitted.bounds, size)
    img = screenshot(p)
    p.close()
    return img


def fitting(session):
    """Beier-Neely beside the thin-plate spline on scan /open/, in (theta, height) and in 3-D."""
    from facevis.fit.generic import read_generic
    from facevis.fit.marks import read_marks
    from facevis.fit.quality import fit_report
    from facevis.fit.stage import fit_generic_mesh

    generic = read_generic(session.generic_mesh, session.generic_contours)
    scan = session.read_scan("open")
    marks = read_marks(session.scans["open"].marks)
    fig, axes = plt.subplots(1, 3, figsize=(13, 5.2), dpi=100)
    ax = axes[0]
    g = np.asarray(generic.mesh.points)[:, :2]
    ax.triplot(g[:, 0], g[:, 1], generic.mesh.regular_faces, lw=0.4, color="0.6")
    ax.set_title("generic mesh", fontsize=10)
    for ax, method in zip(axes[1:], ("beier-neely", "tps")):
        f = fit_generic_mesh(scan, marks, generic=generic, method=method)
        r = fit_report(scan, f, crosscheck=False)
        th = np.column_stack([f.point_data["theta"], f.point_data["height"]])
        ax.triplot(th[:, 0], th[:, 1], f.regular_faces, lw=0.4, color="0.45")
        for c in marks.contours.values():
            c = np.asarray(c)
            ax.plot(c[:, 0], c[:, 1], "-", lw=1.2, color="tab:red")
        ax.set_title(f"{method} on /open/: scan-to-mesh RMS {r['distance']['rms']:.3f} mm, "
                     f"{r['triangles']['n_flipped']} flips", fontsize=9)
    for ax in axes:
        ax.set_xlim(np.pi + 0.85, np.pi - 0.85)
        ax.set_ylim(-95, 100)
        ax.set_aspect(1 / 90)
        ax.set_xlabel("theta (rad)")
    axes[0].set_ylabel("height (mm)")
    fig.tight_layout()
    fig.savefig(STATIC / "fit_methods.png")
    plt.close(fig)


def fran(root):
    """Fran fitted: the textured scan, the fitted mesh, the heatmap."""
    from facevis.fit.generic import read_generic
    from facevis.fit.stage import fit_generic_mesh
    from facevis.render.fit import render_fit_heatmaps
    from facevis.render.scans import render_front

    s = load_session(root / "sample_data" / "fran")
    generic = read_generic(s.generic_mesh, s.generic_contours)
    scan = s.read_scan("fran")
    fitted = fit_generic_mesh(scan, s.scans["fran"].marks, generic=generic)
    a = render_front(scan_to_mesh(scan), texture=scan.texture, window_size=(420, 520),
                     background=(0.74, 0.77, 0.82))
    b = _fitted_view(scan, fitted)
    c = render_fit_heatmaps([("fran", scan, fitted)], tile_size=(420, 520))
    fig, axes = plt.subplots(1, 3, figsize=(13, 6), dpi=100, gridspec_kw={"width_ratios": [1, 1, 1]})
    for ax, img, title in zip(axes, (a, b, c), ("Fran: the scan (1999, VTK example data)",
                                                 "the generic mesh fitted (544 nodes)",
                                                 "scan-to-mesh signed distance")):
        ax.imshow(img)
        ax.set_title(title, fontsize=10)
        ax.axis("off")
    fig.tight_layout()
    fig.savefig(STATIC / "fran_fit.png")
    plt.close(fig)


def lip_closures(session):
    """The lip gap over the sentence: measured, plain blend, and corrected without the lip markers."""
    import tempfile

    import pyvista as pv

    from facevis.conventions import BILABIALS
    from facevis.fit.generic import marker_nodes
    from facevis.io.annotations import read_phonemes
    from facevis.io.markers import read_markers
    from facevis.io.tables import read_weights_csv
    from facevis.kinematics.solve import solve_session
    from facevis.kinematics.synthesis import local_correction
    from facevis.kinematics.weights import blend

    with tempfile.TemporaryDirectory() as tmp:     # the paper's procedure, whose failure the figure shows
        solve_session(session, tmp, time_series=False, method="lstsq", registration="lstsq", prior_sd=None,
                      offsets=False, robust=False)
        times, weights, shapes = read_weights_csv(Path(tmp) / "solve" / "weights.csv")
        head = read_markers(Path(tmp) / "solve" / "markers_head.trc")
        meshes = [pv.read(Path(tmp) / "solve" / "basis" / f"{s}.vtp") for s in shapes]
    names = list(head.names)
    u, lo = (names.index(n) for n in session.lip_markers)
    nodes = marker_nodes(meshes[0], names)
    basis = np.stack([np.asarray(m.points) for m in meshes])
    meas = np.asarray(head.positions)
    others = np.ones(len(names), bool)
    others[[u, lo]] = False
    plain, corr = [], []
    for f in range(len(times)):
        p = blend(basis, weights[f])
        plain.append(np.linalg.norm(p[nodes[u]] - p[nodes[lo]]))
        c = local_correction(p, nodes[others], meas[f][others])
        corr.append(np.linalg.norm(c[nodes[u]] - c[nodes[lo]]))
    mgap = np.linalg.norm(meas[:, u] - meas[:, lo], axis=1)
    phon = read_phonemes(session.phonemes)
    fig, ax = plt.subplots(figsize=(10, 4.0), dpi=150)
    for ph, a, b in phon:
        if ph in BILABIALS:
            ax.axvspan(a, b, color="0.88")
            ax.text((a + b) / 2, 0.6, f"/{ph}/", ha="center", fontsize=9)
    ax.plot(times, mgap, color="black", lw=1.6, label="measured (markers)")
    ax.plot(times, plain, color="tab:red", lw=1.2, label="synthesized: blend of the 8 basis shapes")
    ax.plot(times, corr, color="tab:blue", lw=1.2, ls="--",
            label="synthesized + local correction (lip markers left out)")
    ax.set_xlabel("time (s)")
    ax.set_ylabel(f"{'-'.join(session.lip_markers)} distance (mm)")
    ax.set_xlim(times[0], times[-1])
    ax.set_ylim(0, None)
    ax.legend(fontsize=8, loc="upper center", bbox_to_anchor=(0.5, -0.16), ncol=3, frameon=False)
    ax.set_title("lip gap of the digital speaker at its lip closures (" + " ".join(f"/{p}/" for p in BILABIALS)
                 + ")", fontsize=10)
    fig.tight_layout()
    fig.savefig(STATIC / "lip_gap.png")
    plt.close(fig)


def joint_solve(session):
    """The joint solve against the paper's procedure: registration per scan, held-out error per marker, weights."""
    import json
    import tempfile

    from facevis.evaluation.reference import evaluate_solution
    from facevis.io.tables import read_weights_csv
    from facevis.kinematics.solve import solve_session

    paper_options = {"method": "lstsq", "registration": "lstsq", "prior_sd": None, "offsets": False, "robust": False}
    reports, weights = {}, {}
    with tempfile.TemporaryDirectory() as tmp:
        for name, options in (("paper", paper_options), ("joint", {})):
            out = Path(tmp) / name
            reports[name] = solve_session(session, out, time_series=False, evaluate=evaluate_solution,
                                          fit_dir=Path(tmp) / "paper" / "fit" if name == "joint" else None,
                                          **options)
            times, weights[name], shapes = read_weights_csv(out / "solve" / "weights.csv")
    names = list(session.face_markers)
    colors = {"paper": "tab:red", "joint": "tab:blue"}
    labels = {"paper": "paper's procedure (--paper)", "joint": "joint solve (default)"}
    fig, axes = plt.subplots(2, 2, figsize=(11, 7.2), dpi=150)
    ax = axes[0, 0]
    x = np.arange(len(shapes))
    for k, name in enumerate(("paper", "joint")):
        reg = reports[name]["truth"]["registration"]["shapes"]
        ax.bar(x + (k - 0.5) * 0.38, [reg[s]["rotation_error_deg"] for s in shapes], 0.38, color=colors[name],
               label=labels[name])
    ax.set_xticks(x, shapes)
    ax.set_ylabel("rotation error of the registration (deg)")
    ax.set_title("(a) each scan's registration against the truth", fontsize=10)
    ax.legend(fontsize=8, frameon=False)
    ax = axes[0, 1]
    x = np.arange(len(names))
    for k, name in enumerate(("paper", "joint")):
        ax.bar(x + (k - 0.5) * 0.38, reports[name]["held_out"]["rms_per_marker"], 0.38, color=colors[name],
               label=f"{labels[name]}: {reports[name]['held_out']['rms']:.2f} mm RMS")
    floor = reports["joint"]["truth"]["registration"]["floor"]
    ax.axhline(floor["fitted_nodes"]["held_out_rms_mm"], color="0.3", lw=1, ls="--",
               label=f"floor, fitted nodes truly registered: {floor['fitted_nodes']['held_out_rms_mm']:.2f} mm")
    ax.axhline(floor["true_basis"]["held_out_rms_mm"], color="0.3", lw=1, ls=":",
               label=f"floor, true markers truly registered: {floor['true_basis']['held_out_rms_mm']:.2f} mm")
    ax.set_xticks(x, names, rotation=90, fontsize=7)
    ax.set_ylabel("held-out marker RMS (mm)")
    ax.set_title("(b) each marker left out of the solve", fontsize=10)
    ax.legend(fontsize=7, frameon=False)
    for ax, name in zip(axes[1], ("paper", "joint")):
        for j, s in enumerate(shapes):
            ax.plot(times, weights[name][:, j], lw=1.1, label=s)
        ax.set_xlabel("time (s)")
        ax.set_ylabel("blend weight")
        ax.set_xlim(times[0], times[-1])
        ax.set_title(f"({'c' if name == 'paper' else 'd'}) weights, {labels[name]}", fontsize=10)
    lo = min(np.nanmin(w) for w in weights.values())
    hi = max(np.nanmax(w) for w in weights.values())
    for ax in axes[1]:
        ax.set_ylim(lo - 0.05, hi + 0.05)
    axes[1, 1].legend(fontsize=7, ncol=4, frameon=False, loc="upper right")
    fig.suptitle(f"{session.name}: the joint solve against the paper's procedure (surface RMS against the truth "
                 f"{reports['paper']['truth']['surface']['rms_mm']:.2f} -> "
                 f"{reports['joint']['truth']['surface']['rms_mm']:.2f} mm)", fontsize=11)
    fig.tight_layout()
    fig.savefig(STATIC / "joint_solve.png")
    plt.close(fig)
    (STATIC / "joint_solve_numbers.json").write_text(json.dumps(
        {k: {"marker_rms_mm": r["marker_rms_mm"], "held_out_rms_mm": r["held_out"]["rms"],
             "surface_rms_mm": r["truth"]["surface"]["rms_mm"],
             "lip_gap_blend_mm": r["truth"]["closure_max_abs_difference_mm"]["blend"],
             "lip_gap_corrected_held_out_mm": r["truth"]["closure_max_abs_difference_mm"]["corrected_held_out"],
             "rotation_error_deg_max": r["truth"]["registration"]["rotation_error_deg_max"],
             "rest_neutral_weight": r["rest_weights"]["neutral_weight"],
             "condition_number": r["condition_number"]} for k, r in reports.items()}, indent=1) + "\n")


def main():
    """Write every figure into docs/_static/; ``via``: the via-point ones only, ``heatmaps``: those with a bar."""
    if sys.argv[1:] == ["via"]:  # only the via-point figures
        return via_points(load_session(SESSION))
    if sys.argv[1:] == ["own"]:  # only the figures of "a speaker of your own" (builds three variants)
        return own_speaker()
    if sys.argv[1:] == ["marks"]:  # only the automatic marks' figures
        return auto_marks(ROOT)
    if sys.argv[1:] == ["joint"]:  # only the joint solve's figure
        return joint_solve(load_session(SESSION))
    if sys.argv[1:] == ["heatmaps"]:  # only the figures with a colour bar
        session = load_session(SESSION)
        fran(ROOT)
        fit_heatmaps(session)
        return error_figures(session)
    session = load_session(SESSION)
    scans_grid(session)
    video_frames(session)
    generic_and_marks(session)
    fitting(session)
    fran(ROOT)
    fit_heatmaps(session)
    error_figures(session)
    lip_closures(session)
    joint_solve(session)
    via_points(session)
    auto_marks(ROOT)
    own_speaker()


def auto_marks(root):
    """docs/marking.rst: automatic marks of two digital-speaker scans and Fran; the model's picture and the video's."""
    import tempfile

    from facevis.landmarks.video import video_landmarks
    from facevis.pipeline.automarks import auto_mark_session
    from facevis.render.landmarks import front_camera_for, render_for_landmarks

    numbers = {}
    with tempfile.TemporaryDirectory() as tmp:
        s = load_session(root / "sample_data" / "digital_speaker")
        report = auto_mark_session(s, Path(tmp) / "ds")
        for name in ("neutral", "open"):
            (STATIC / f"automarks_{name}.png").write_bytes((Path(tmp) / "ds" / f"{name}.png").read_bytes())
        numbers["digital_speaker"] = {k: e["median_error_mm"] for k, e in report["scans"].items()}
        fran_report = auto_mark_session(load_session(root / "sample_data" / "fran"), Path(tmp) / "fran")
        (STATIC / "automarks_fran.png").write_bytes((Path(tmp) / "fran" / "fran.png").read_bytes())
        numbers["fran"] = fran_report["scans"]["fran"]["median_error_mm"]
    (STATIC / "automarks_numbers.json").write_text(json.dumps(numbers, indent=1) + "\n")
    # the picture the model sees, with its landmarks, beside a frame of the video with the tracked landmarks
    from facevis.landmarks.model import FaceLandmarker

    fl = FaceLandmarker()
    scan = s.read_scan("neutral")
    mesh = scan_to_mesh(scan)
    camera = front_camera_for(mesh)
    image, _ = render_for_landmarks(mesh, scan.texture, camera)
    found = fl(image)
    tracked = video_landmarks(s.video, landmarker=fl)
    k = 90
    frame = dict(read_video_frames(s.video, [k]))[k]
    fig, axes = plt.subplots(1, 2, figsize=(11, 4.6), dpi=110)
    axes[0].imshow(image[40:470, 60:450])
    axes[0].plot(found.uv[:, 0] - 60, found.uv[:, 1] - 40, ".", ms=1.6, color="#00d060")
    axes[0].set_title("scan neutral rendered from the front: the 468 landmarks", fontsize=9)
    axes[1].imshow(frame[40:440, 120:520])
    axes[1].plot(tracked.uv[k, :, 0] - 120, tracked.uv[k, :, 1] - 40, ".", ms=1.6, color="#00d060")
    axes[1].set_title(f"video frame {k}: the landmarks tracked from frame 0", fontsize=9)
    for ax in axes:
        ax.axis("off")
    fig.tight_layout()
    fig.savefig(STATIC / "automarks_landmarks.png")
    plt.close(fig)


def own_speaker():
    """docs/own_speaker.rst: a fold and its picture, an adapted generic mesh, variants' fits and views."""
    import json as _json
    import shutil
    import tempfile

    from facevis_apps.cli import main as cli

    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        roots = {}
        for n in ("real-proportions", "markers24", "lab-rotated"):     # as a user builds them
            cli(["sample", "build", "--variant", n, "--no-video", "--out", str(tmp / n)])
            roots[n] = tmp / n
        # a fold: the upper and lower lip midline markers swapped on scan o of the default speaker
        bad = tmp / "swapped"
        shutil.copytree(roots["lab-rotated"], bad)
        marks = bad / "marks" / "o.json"
        d = _json.loads(marks.read_text())
        upper, lower = load_session(bad).lip_markers
        d["markers"][upper], d["markers"][lower] = d["markers"][lower], d["markers"][upper]
        marks.write_text(_json.dumps(d))
        cli(["fit", str(bad), "--out", str(tmp / "fold"), "--no-crosscheck", "--no-figures"])
        _shrink(tmp / "fold" / "fit_fold_o.png", STATIC / "own_fold.png", 0.7)
        cli(["generic", "adapt", str(roots["markers24"]), "--out", str(tmp / "adapted")])
        _shrink(tmp / "adapted" / "adaptation.png", STATIC / "own_adaptation.png", 0.7)
        cli(["fit", str(roots["real-proportions"]), "--out", str(tmp / "real"), "--no-crosscheck"])
        _shrink(tmp / "real" / "fit" / "heatmaps.png", STATIC / "own_real_fit.png", 0.55)
        cli(["run", str(roots["lab-rotated"]), "--out", str(tmp / "rotated"), "--no-crosscheck"])
        _shrink(tmp / "rotated" / "figures" / "error_heatmap.png", STATIC / "own_rotated_heatmap.png", 0.4)


def via_points(session):
    """The sweep and a lip marker's trajectory with its via points (docs/via_points.rst)."""
    import shutil
    import tempfile

    from facevis.figures.viapoints import write_compression_figures
    from facevis.io.markers import read_markers
    from facevis.kinematics.viapoints import compress_markers

    markers = read_markers(session.markers)
    via = compress_markers(markers, tol=0.3)
    with tempfile.TemporaryDirectory() as tmp:
        write_compression_figures(markers, via, Path(tmp), marker="LLC")
        _shrink(Path(tmp) / "sweep.png", STATIC / "via_sweep.png", 0.6)
        _shrink(Path(tmp) / "trajectory.png", STATIC / "via_trajectory.png", 0.6)
        shutil.copy(Path(tmp) / "sweep.json", STATIC / "via_sweep.json")


def _shrink(src, dst, factor):
    """Write ``src`` resized by ``factor`` to ``dst`` (figures for the docs stay small)."""
    import OpenImageIO as oiio

    buf = oiio.ImageBuf(str(src))
    spec = buf.spec()
    roi = oiio.ROI(0, int(spec.width * factor), 0, int(spec.height * factor), 0, 1, 0, spec.nchannels)
    oiio.ImageBufAlgo.resize(buf, roi=roi).write(str(dst))


def fit_heatmaps(session):
    """The fit heatmaps and histograms of the digital speaker, as `facevis fit` writes them, and the API example."""
    import shutil
    import tempfile

    import pyvista as pv

    from facevis.fit.stage import fit_session
    from facevis.pipeline.figures import fit_figures
    from facevis.render.fit import render_fit_heatmaps

    with tempfile.TemporaryDirectory() as tmp:
        fit_session(session, tmp, crosscheck=False)
        fit_figures(session, tmp)
        _shrink(Path(tmp) / "fit" / "heatmaps.png", STATIC / "fit_heatmaps.png", 0.6)
        shutil.copy(Path(tmp) / "fit" / "histogram.png", STATIC / "fit_histogram.png")
        items = [(name, session.read_scan(name), pv.read(Path(tmp) / "fit" / f"{name}.vtp")) for name in session.scans]
    render_fit_heatmaps(items, STATIC / "fit_heatmaps_example.png", tolerance=0.1, tile_size=(240, 300))


def error_figures(session, time_s=1.17):
    """The error field pages' heatmap and comparison: the digital speaker solved, the frame nearest ``time_s``."""
    import tempfile

    from facevis.evaluation.reference import reference_error_frames
    from facevis.fit.stage import fit_session
    from facevis.io.markers import read_markers
    from facevis.kinematics.solve import read_solve, solve_session
    from facevis.render.errors import render_error_comparison, render_error_heatmap

    with tempfile.TemporaryDirectory() as tmp:
        fit_session(session, tmp, crosscheck=False)
        solve_session(session, tmp, fit_dir=Path(tmp) / "fit")
        rec = read_markers(session.markers)
        k = int(np.argmin(np.abs(np.asarray(rec.times) - time_s)))
        e = reference_error_frames(session, Path(tmp) / "solve", frames=[k])[0]
        front, up = read_solve(Path(tmp) / "solve", session=session).face_axes()
    render_error_heatmap(e["mesh"], e["held_out"], markers_measured=e["markers_measured"],
                         markers_synth=e["markers_synth"], labels=e["names"], vmax=2.5, front=front,
                         up=up, title=f"held-out error estimate, t = {e['time_s']:.2f} s",
                         path=STATIC / "error_heatmap.png")
    render_error_comparison(e["mesh"], e["estimate"], e["held_out"], e["truth"],
                            markers_measured=e["markers_measured"], markers_synth=e["markers_synth"], vmax=2.5,
                            front=front, up=up,
                            title=f"digital speaker, t = {e['time_s']:.2f} s, radius 20 mm, reach 2",
                            path=STATIC / "error_comparison.png")


if __name__ == "__main__":
    main()
