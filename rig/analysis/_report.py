"""`rig analyze --report DIR`: PNG plots, one self-contained HTML page, the per-frame CSV and a Rerun replay.

Files: ``report.html`` (plots embedded as base64, readable offline), ``fig10_theta_vs_theta1.png``,
``errors_vs_theta1.png``, ``backlash.png``, ``time_series.png`` (+ ``truth_errors.png`` on sim datasets),
``frames.csv`` (RESULT_COLUMNS of rig.analysis._analyze), ``summary.json`` (the --json object) and ``replay.rrd``.
"""

from __future__ import annotations

from rig.errors import RigError

import base64
import html
import json
import math
from pathlib import Path

import numpy as np

from rig.analysis._analyze import RESULT_COLUMNS, Analysis, jsonable
from rig.model import forward

EXT_COLOR, RET_COLOR, MODEL_COLOR, FIT_COLOR = "#1f77b4", "#d62728", "#222222", "#2ca02c"


def _plt():
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    return plt


def _split(f):
    d = f["direction"].to_numpy()
    return (("extension", d > 0, EXT_COLOR), ("retraction", d < 0, RET_COLOR))


def _model_curves(a: Analysis):
    """Nominal and identified θ2, θ3 over the measured θ1 range (degrees)."""
    th1 = a.frames["theta1_deg"].to_numpy()
    th1 = th1[np.isfinite(th1)]
    if th1.size == 0:
        return None
    grid = np.radians(np.linspace(th1.min(), th1.max(), 200))
    out = {"theta1": np.degrees(grid)}
    for label, design in (("nominal", a.design),
                          ("identified", a.identification.design if a.identification else None)):
        if design is not None:
            pose = forward(design, grid, check=False)
            out[label] = (np.degrees(pose.theta2), np.degrees(pose.theta3))
    return out


def plot_fig10(a: Analysis, path: Path) -> Path:
    """θ2 and θ3 against the measured θ1: measured (per direction), nominal model, identified as-built model."""
    plt = _plt()
    f = a.frames
    fig, ax = plt.subplots(figsize=(7.5, 5))
    for name, m, color in _split(f):
        ax.plot(f["theta1_deg"][m], f["theta2_deg"][m], ".", ms=2, color=color, label=f"θ2 measured, {name}")
        ax.plot(f["theta1_deg"][m], f["theta3_deg"][m], "x", ms=2, color=color, label=f"θ3 measured, {name}")
    curves = _model_curves(a)
    if curves:
        for label, style, color in (("nominal", "-", MODEL_COLOR), ("identified", "--", FIT_COLOR)):
            if label in curves:
                ax.plot(curves["theta1"], curves[label][0], style, color=color, lw=1.2, label=f"model θ2 ({label})")
                ax.plot(curves["theta1"], curves[label][1], style, color=color, lw=1.2, alpha=0.7,
                        label=f"model θ3 ({label})")
    ax.set_xlabel("θ1 measured (deg)")
    ax.set_ylabel("joint angle (deg)")
    ax.set_title("Measured vs model (paper Fig. 10)")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=7, ncol=2)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def plot_errors(a: Analysis, path: Path) -> Path:
    plt = _plt()
    f = a.frames
    fig, axes = plt.subplots(2, 2, figsize=(9, 5.5), sharex=True)
    for row, j in enumerate((2, 3)):
        for name, m, color in _split(f):
            axes[row, 0].plot(f["theta1_deg"][m], f[f"err{j}_deg"][m], ".", ms=2, color=color, label=name)
            axes[row, 1].plot(f["theta1_deg"][m], f[f"pct{j}"][m], ".", ms=2, color=color, label=name)
        axes[row, 0].set_ylabel(f"θ{j} − model (deg)")
        axes[row, 1].set_ylabel(f"θ{j} error (%)")
        axes[row, 1].axhline(10, color="k", lw=0.8, ls=":")
    for ax in axes.ravel():
        ax.grid(alpha=0.3)
    axes[1, 0].set_xlabel("θ1 measured (deg)")
    axes[1, 1].set_xlabel("θ1 measured (deg)")
    axes[0, 0].legend(fontsize=7)
    fig.suptitle("Per-frame error against the nominal model (dotted: the paper's 10 %)")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def plot_backlash(a: Analysis, path: Path) -> Path:
    """θj − predictor against the predictor per direction: the two bands are b_j apart."""
    plt = _plt()
    f = a.frames
    fig, axes = plt.subplots(1, 3, figsize=(12, 3.8))
    labels = ("θ1 − θ1(stroke)", "θ2 − θ2(θ1)", "θ3 − θ3(θ1, θ2)")
    for ax, j, label in zip(axes, (1, 2, 3), labels):
        engaged = f[f"engaged{j}"].to_numpy(bool)
        for name, m, color in _split(f):
            ax.plot(f[f"pred{j}_deg"][m & ~engaged], f[f"resid{j}_deg"][m & ~engaged], ".", ms=1.5, color="#bbbbbb")
            ax.plot(f[f"pred{j}_deg"][m & engaged], f[f"resid{j}_deg"][m & engaged], ".", ms=2, color=color,
                    label=name)
        b = a.backlash[f"theta{j}"]
        gap = "n/a" if b["gap"] is None else f"{b['gap']:.3f}° ± {b['ci95'] or 0:.3f}"
        ax.set_title(f"joint {j}: backlash {gap}", fontsize=9)
        ax.set_xlabel(f"predicted θ{j} (deg)")
        ax.set_ylabel(f"{label} (deg)")
        ax.grid(alpha=0.3)
    axes[0].legend(fontsize=7)
    fig.suptitle("Backlash: residual against the kinematic predictor (grey: play being taken up, not used)")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def plot_time_series(a: Analysis, path: Path) -> Path:
    plt = _plt()
    f = a.frames
    fig, (ax1, ax2) = plt.subplots(2, 1, figsize=(10, 5), sharex=True)
    for j, color in zip((1, 2, 3), ("#1f77b4", "#ff7f0e", "#2ca02c")):
        ax1.plot(f["t_s"], f[f"theta{j}_deg"], color=color, lw=0.8, label=f"θ{j} measured")
        ax1.plot(f["t_s"], f[f"theta{j}_model_deg"], color=color, lw=0.8, ls="--", label=f"θ{j} model")
    ax1.set_ylabel("deg")
    ax1.legend(fontsize=7, ncol=3)
    ax2.plot(f["t_s"], f["stroke_mm"], color="k", lw=0.8, label="stroke (telemetry)")
    if np.isfinite(f["stroke_cmd_mm"]).any():
        ax2.plot(f["t_s"], f["stroke_cmd_mm"], color="grey", lw=0.8, ls=":", label="stroke commanded")
    ax2.set_ylabel("mm")
    ax2.set_xlabel("t (s)")
    ax2.legend(fontsize=7)
    for ax in (ax1, ax2):
        ax.grid(alpha=0.3)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def plot_truth(a: Analysis, path: Path) -> Path:
    plt = _plt()
    f = a.frames
    fig, ax = plt.subplots(figsize=(6.5, 3.5))
    for j in (1, 2, 3):
        d = (f[f"theta{j}_deg"] - f[f"truth_theta{j}_deg"]).to_numpy()
        d = d[np.isfinite(d)]
        if d.size:
            ax.hist(d, bins=60, histtype="step", label=f"θ{j}: rms {np.sqrt(np.mean(d**2)):.3f}°")
    ax.set_xlabel("measured − truth (deg)")
    ax.set_ylabel("frames")
    ax.set_title("Software's own error (simulated truth)")
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


# -- HTML ------------------------------------------------------------------------------------------------------
def _fmt(v, digits=3):
    if v is None or (isinstance(v, float) and not math.isfinite(v)):
        return "–"
    if isinstance(v, float):
        return f"{v:.{digits}f}"
    return html.escape(str(v))


def _table(header, rows) -> str:
    head = "".join(f"<th>{html.escape(h)}</th>" for h in header)
    body = "".join("<tr>" + "".join(f"<td>{c}</td>" for c in row) + "</tr>" for row in rows)
    return f"<table><thead><tr>{head}</tr></thead><tbody>{body}</tbody></table>"


def _img(path: Path, alt: str) -> str:
    data = base64.b64encode(path.read_bytes()).decode("ascii")
    return f'<figure><img alt="{html.escape(alt)}" src="data:image/png;base64,{data}"><figcaption>{html.escape(alt)}' \
           f"</figcaption></figure>"


def render_html(a: Analysis, images: list[tuple[Path, str]]) -> str:
    s = a.summary()
    parts = [f"<h1>rig analysis: {html.escape(Path(a.source).name)}</h1>",
             f"<p>Dataset <code>{html.escape(a.source)}</code>, status <b>{html.escape(a.status)}</b>, "
             f"{s['frames']} frames, {s['valid_frames']} with all three angles. Design <code>"
             f"{html.escape(a.design.name)}</code>.</p>"]
    verdict = []
    for j in (2, 3):
        p = s[f"theta{j}"]["max_error_percent"]
        if p is not None:
            verdict.append(f"θ{j} max error {p:.1f} % ({'within' if p < 10 else 'beyond'} the paper's 10 %)")
    if verdict:
        parts.append("<p class='verdict'>" + "; ".join(verdict) + ".</p>")
    rows = []
    for j in (1, 2, 3):
        for split in ("all", "extension", "retraction"):
            st = s[f"theta{j}"] if split == "all" else s[f"theta{j}"][split]
            rows.append([f"θ{j}", split, st["frames"], _fmt(st["rms_error_deg"]), _fmt(st["max_abs_error_deg"]),
                         _fmt(st["max_error_percent"], 2)])
    parts += ["<h2>Measured vs model</h2>",
              f"<p>{html.escape(s['percent_error_definition'])}.</p>",
              _table(["joint", "direction", "frames", "RMS (deg)", "max |err| (deg)", "max % error"], rows)]
    rows = []
    for j in (1, 2, 3):
        h, b = s["hysteresis"][f"theta{j}"], s["backlash"][f"theta{j}"]
        fit = (s["identification"] or {}).get("variables", {}).get(f"b{j}_deg")
        truth = ((s["truth_check"] or {}).get("backlash") or {}).get(f"theta{j}", {}).get("truth")
        rows.append([f"θ{j}", _fmt(h["gap"]), f"{_fmt(b['gap'])} ± {_fmt(b['ci95'])}",
                     f"{_fmt(fit['value'])} ± {_fmt(1.96 * fit['std'])}" if fit else "–", _fmt(truth)])
    parts += ["<h2>Hysteresis and backlash</h2>",
              "<p>Hysteresis: gap between the retraction and extension curves of θ1 vs stroke, θ2 and θ3 vs "
              "measured θ1. Backlash: gap of θj against its kinematic predictor (binned medians, frames past the play "
              "take-up), and the width fitted jointly with the as-built design. ± is the 95 % interval.</p>",
              _table(["joint", "hysteresis (deg)", "backlash, binned (deg)", "backlash, fitted (deg)", "truth (deg)"],
                     rows)]
    sync = s.get("sync") or {}
    if sync:
        if sync.get("latency_ms") is not None:
            lo, hi = sync.get("latency_ci_ms") or (None, None)
            how = ("the sync LED: frames placed on the device clock, the fit's latency held"
                   if sync.get("source") == "led" else "the two-speed profile (the as-built fit's free latency)")
            text = f"{sync['latency_ms']:.1f} ms (95 % CI {_fmt(lo, 1)} … {_fmt(hi, 1)}) from {how}"
        else:
            text = f"not measured: {sync.get('note') or sync.get('led_note') or 'no source'}"
        truth = (s.get("truth_check") or {}).get("camera_latency_ms")
        parts += ["<h2>Camera latency</h2>", f"<p>{html.escape(text)}"
                  + (f"; injected (sim truth): {truth:g} ms" if isinstance(truth, (int, float)) else "")
                  + (f". LED: {html.escape(sync['led_note'])}" if sync.get("led_note") else "") + ".</p>"]
    ident = s["identification"]
    if ident:
        tv = (s["truth_check"] or {}).get("variables", {})
        rows = []
        for k, v in ident["variables"].items():
            t = tv.get(k, {})
            rows.append([k, _fmt(v["nominal"]), _fmt(v["value"]), _fmt(v["deviation"]),
                         f"[{_fmt(v['ci95'][0])}, {_fmt(v['ci95'][1])}]", _fmt(v["data_share"], 2),
                         "yes" if v["identified"] else "prior", _fmt(t.get("truth")),
                         ("yes" if t.get("within_ci") else "no") if t else "–"])
        parts += ["<h2>As-built identification</h2>",
                  f"<p>{html.escape(ident['method'])}. Residual σ per channel: "
                  + ", ".join(f"{k} {v:.3f}°" for k, v in ident["residual_sigma_deg"].items())
                  + f"; frames used: {ident['frames_used'].get('frames')}. Data share = 1 − posterior/prior "
                  "variance; 'prior' rows are not determined by these data and stay near nominal.</p>",
                  _table(["variable", "nominal", "identified", "deviation", "95 % CI", "data share", "identified",
                          "truth", "truth in CI"], rows)]
    if s["link_lengths_mm"]:
        rows = [[k, _fmt(v["nominal"]), _fmt(v["mean"]), _fmt(v["std"]), _fmt(v["deviation"]), v["frames"]]
                for k, v in s["link_lengths_mm"].items()]
        parts += ["<h2>Link lengths from the markers</h2>",
                  "<p>Distances J1-J2, J2-J3, J3-TIP on the calibrated plane; the fit holds these at nominal.</p>",
                  _table(["link", "nominal (mm)", "measured mean", "std", "deviation", "frames"], rows)]
    if s["truth_errors"]:
        rows = [[k, v.get("frames"), _fmt(v.get("rms_error_deg", v.get("rms_error_mm"))),
                 _fmt(v.get("max_abs_error_deg")), _fmt(v.get("mean_error_deg"))] for k, v in s["truth_errors"].items()]
        parts += ["<h2>Measurement vs simulated truth</h2>",
                  _table(["quantity", "frames", "RMS", "max |err|", "mean"], rows)]
    parts.append("<h2>Plots</h2>")
    parts += [_img(p, alt) for p, alt in images]
    parts.append("<h2>Skipped / problems</h2>")
    parts.append("<ul>" + "".join(f"<li>{html.escape(p)}</li>" for p in s["skipped"]) + "</ul>"
                 if s["skipped"] else "<p>None: every row was usable.</p>")
    style = ("body{font-family:sans-serif;max-width:1100px;margin:2em auto;color:#222}table{border-collapse:collapse;"
             "margin:1em 0}td,th{border:1px solid #ccc;padding:3px 8px;font-size:13px;text-align:right}"
             "th{background:#f3f3f3}img{max-width:100%}figure{margin:1em 0}.verdict{font-weight:bold}")
    return (f"<!DOCTYPE html><html><head><meta charset='utf-8'><title>rig analysis</title><style>{style}</style>"
            f"</head><body>{''.join(parts)}</body></html>\n")


# -- Rerun replay ----------------------------------------------------------------------------------------------
def write_replay(a: Analysis, path: Path) -> Path:
    """Rerun 0.41 recording in recording.rrd's entity tree and units (rig.data._rerun.ENTITIES): angles, errors and
    stroke per frame; the measured and model linkage in mm in the plane frame (3D); with a calibration also the
    camera (Pinhole + pose) and its view in pixels (images, detected markers, the model reprojected)."""
    import rerun as rr

    from rig.data._rerun import (LINKAGE_MM, MEASURED_COLOR, MODEL_COLOR, MODEL_MM, blueprint, duration_column,
                                 log_camera, strips_3d)

    f = a.frames
    rec = rr.RecordingStream("rig_analysis", send_properties=False)
    rec.save(str(path), default_blueprint=blueprint())
    frame_nr = f["frame"].to_numpy().astype(np.int64)
    t_s = f["t_s"].to_numpy(float)
    indexes = [rr.TimeColumn("frame", sequence=frame_nr), duration_column("time", t_s)]
    series = {f"rig/angles/theta{j}/measured": f[f"theta{j}_deg"] for j in (1, 2, 3)}
    series.update({f"rig/angles/theta{j}/model": f[f"theta{j}_model_deg"] for j in (1, 2, 3)})
    series.update({f"rig/errors/theta{j}": f[f"err{j}_deg"] for j in (1, 2, 3)})
    series["rig/actuator/stroke_at_frame"] = f["stroke_mm"]
    for entity, values in series.items():
        rec.send_columns(entity, indexes=indexes, columns=rr.Scalars.columns(scalars=values.to_numpy(float)))
    cal = a.calibration if getattr(a.calibration, "plane", None) is not None else None
    # Linkage in mm in the plane frame (z = 0), as in recording.rrd. Measured: the markers mapped onto the plane
    # (with a calibration), else the chain J1-J2-J3-TIP of the measured angles; model: the whole linkage (with
    # couplers) at the measured θ1.
    d = a.design
    th = [np.radians(f[f"theta{j}_deg"].to_numpy(float)) for j in (1, 2, 3)]
    ok = np.isfinite(th[0]) & np.isfinite(th[1]) & np.isfinite(th[2])
    names = ("J1", "J2", "J3", "TIP")
    px = np.stack([f[[f"{n}_x", f"{n}_y"]].to_numpy(float) for n in names], axis=1)   # (frames, 4, 2)
    if cal is not None:
        seen = np.isfinite(px).all(axis=2)
        mm = np.full_like(px, np.nan)
        if seen.any():
            mm[seen] = cal.pixel_to_plane(px[seen])
        measured = [(i, mm[i][seen[i]]) for i in range(len(f)) if seen[i].sum() >= 2]
    else:
        e = lambda a_: np.stack([np.cos(a_), np.sin(a_)], axis=-1)  # noqa: E731
        j2 = d.l1 * e(th[0][ok])
        j3 = j2 + d.l2 * e(th[1][ok])
        tip = j3 + d.l3 * e(th[2][ok])
        measured = [(i, np.array([(0.0, 0.0), a2, a3, a4])) for i, a2, a3, a4 in zip(np.flatnonzero(ok), j2, j3, tip)]
    if measured:
        rows = np.array([i for i, _ in measured])
        rec.send_columns(LINKAGE_MM, indexes=[rr.TimeColumn("frame", sequence=frame_nr[rows]),
                                              duration_column("time", t_s[rows])],
                         columns=rr.LineStrips3D.columns(strips=strips_3d([m for _, m in measured]),
                                                         colors=[MEASURED_COLOR] * len(measured)))
    if ok.any():
        pose = forward(d, th[0][ok], check=False)
        p = pose.points
        model = [[[p["J1"][i], p["J2"][i], p["J3"][i], p["TIP"][i]], [p["C1A"][i], p["C1B"][i]],
                  [p["C2A"][i], p["C2B"][i]]] for i in range(int(ok.sum()))]
        good = [all(np.isfinite(np.asarray(pt)).all() for strip in m for pt in strip) for m in model]
        if any(good):
            sel = np.flatnonzero(good)
            idx = [rr.TimeColumn("frame", sequence=frame_nr[ok][sel]), rr.TimeColumn("time", duration=t_s[ok][sel])]
            strips = strips_3d([st for i in sel for st in model[i]])
            rec.send_columns(MODEL_MM, indexes=idx,
                             columns=rr.LineStrips3D.columns(strips=strips,
                                                             colors=[MODEL_COLOR] * len(strips)).partition([3] * len(sel)))
    if cal is not None:
        log_camera(rec, cal)
        _replay_camera(rec, a, frame_nr, t_s)
    rec.log("rig/analysis/summary", rr.TextDocument(json.dumps(jsonable(a.summary()), indent=1),
                                                    media_type=rr.MediaType.TEXT), static=True)
    rec.flush()
    rec.disconnect()
    return path


#: At most this many camera images go into replay.rrd (JPEG); markers and model overlays go in for every frame.
#: (recording.rrd holds every frame's image as the run logged it.)
REPLAY_MAX_IMAGES = 300


def _replay_camera(rec, a: Analysis, frame_nr, t_s) -> None:
    """Camera view in pixels: detected markers and the measured chain (every frame), the model linkage at the
    measured θ1 reprojected through the calibration (every frame), and every k-th recorded image as JPEG."""
    import cv2
    import rerun as rr

    from rig.data._rerun import IMAGE, LINKAGE_PX, MARKERS, MARKER_COLORS, MEASURED_COLOR, MODEL_COLOR, MODEL_PX

    f = a.frames
    names = ("J1", "J2", "J3", "TIP")
    pts = np.stack([f[[f"{n}_x", f"{n}_y"]].to_numpy(float) for n in names], axis=1)   # (frames, 4, 2)
    ok = np.isfinite(pts).all(axis=2)
    rows = np.flatnonzero(ok.any(axis=1))
    if rows.size:
        idx = [rr.TimeColumn("frame", sequence=frame_nr[rows]), rr.TimeColumn("time", duration=t_s[rows])]
        flat = np.concatenate([pts[i][ok[i]] for i in rows])
        labels = [n for i in rows for n, seen in zip(names, ok[i]) if seen]
        rec.send_columns(MARKERS, indexes=idx,
                         columns=rr.Points2D.columns(positions=flat, labels=labels,
                                                     colors=[MARKER_COLORS[n] for n in labels],
                                                     radii=np.full(len(labels), 4.0, np.float32)
                                                     ).partition(ok[rows].sum(axis=1).tolist()))
    chains = np.flatnonzero(ok.sum(axis=1) >= 2)
    if chains.size:
        idx = [rr.TimeColumn("frame", sequence=frame_nr[chains]), rr.TimeColumn("time", duration=t_s[chains])]
        rec.send_columns(LINKAGE_PX, indexes=idx,
                         columns=rr.LineStrips2D.columns(strips=[pts[i][ok[i]] for i in chains],
                                                         colors=[MEASURED_COLOR] * chains.size))
    th1 = np.radians(f["theta1_deg"].to_numpy(float))
    good = np.flatnonzero(np.isfinite(th1))
    if good.size:
        pose = forward(a.design, th1[good], check=False)
        chain = np.stack([pose.points[n] for n in ("J1", "J2", "J3", "TIP", "C1A", "C1B", "C2A", "C2B")], axis=1)
        fine = np.isfinite(chain).all(axis=(1, 2))
        good, chain = good[fine], chain[fine]
        if good.size:
            px = a.calibration.plane_to_pixel(chain.reshape(-1, 2)).reshape(chain.shape)
            strips = [s for c in px for s in (c[0:4].tolist(), c[4:6].tolist(), c[6:8].tolist())]
            idx = [rr.TimeColumn("frame", sequence=frame_nr[good]), rr.TimeColumn("time", duration=t_s[good])]
            rec.send_columns(MODEL_PX, indexes=idx,
                             columns=rr.LineStrips2D.columns(strips=strips, colors=[MODEL_COLOR] * len(strips)
                                                             ).partition([3] * good.size))
    if not a.dataset_path or "image" not in f:
        return
    from rig.data import open_dataset
    try:
        ds = open_dataset(a.dataset_path)
    except Exception:  # noqa: BLE001 - the overlay is optional
        return
    with_image = np.flatnonzero(f["image"].astype(str).str.len().to_numpy() > 0)
    step = max(1, int(np.ceil(with_image.size / REPLAY_MAX_IMAGES)))
    for i in with_image[::step]:
        try:
            image = ds.read_image({"image": f["image"].iloc[i]})
        except RigError:   # a refused image (bomb, not a regular file): the replay goes without it
            continue
        if image is None:
            continue
        ok_jpg, buf = cv2.imencode(".jpg", image, [cv2.IMWRITE_JPEG_QUALITY, 75])
        if ok_jpg:
            rec.set_time("frame", sequence=int(frame_nr[i]))
            rec.set_time("time", duration=float(t_s[i]))
            rec.log(IMAGE, rr.EncodedImage(contents=buf.tobytes(), media_type="image/jpeg"))


def write_report(a: Analysis, out_dir: str | Path, *, replay: bool = True) -> dict:
    """Write every report file into ``out_dir`` (created); returns {name: path}."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    images = [(plot_fig10(a, out / "fig10_theta_vs_theta1.png"), "θ2, θ3 against θ1: measured and model"),
              (plot_errors(a, out / "errors_vs_theta1.png"), "error against the model over θ1"),
              (plot_backlash(a, out / "backlash.png"), "backlash: residual against the kinematic predictor"),
              (plot_time_series(a, out / "time_series.png"), "angles and stroke over time")]
    if a.truth_errors:
        images.append((plot_truth(a, out / "truth_errors.png"), "measured − simulated truth"))
    files = {p.name: str(p) for p, _ in images}
    cols = [c for c in RESULT_COLUMNS if c in a.frames.columns]
    a.frames[cols].to_csv(out / "frames.csv", index=False, float_format="%.6g")
    files["frames.csv"] = str(out / "frames.csv")
    (out / "summary.json").write_text(json.dumps(jsonable(a.summary()), indent=1) + "\n")
    files["summary.json"] = str(out / "summary.json")
    (out / "report.html").write_text(render_html(a, images), encoding="utf-8")
    files["report.html"] = str(out / "report.html")
    if replay:
        files["replay.rrd"] = str(write_replay(a, out / "replay.rrd"))
    return files
