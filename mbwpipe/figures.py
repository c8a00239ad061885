"""Figures of the reports, as SVG bytes: loops and scans (evaluate), the gap (diagnose), the blind check.

The figures of Habineza et al. 2015 a reader of a report wants beside its
tables: the loops before and after compensation (Fig. 6, 9), the Lissajous
scan against its reference with the linear baseline (Fig. 10), the tracking
at scan rates; for a diagnosis, the classical residual by segment class and
the share of the gap each found effect accounts for; for a blind check, the
confusion matrix and the distribution of the held-out shrinkage.

Every function takes what its report already holds (the result dataclass and,
for evaluate, the recordings it read) and returns the SVG's bytes, or None
when the inputs do not give that figure; nothing is computed beyond picking
and thinning samples.  matplotlib is imported inside the functions (``import
mbwpipe`` does not pay for it); each figure is drawn on its own Agg canvas,
never a display, with matplotlib's default style whatever the user's
``matplotlibrc``, a fixed SVG hash salt and no date or version in the file:
the same inputs give the same bytes.

Conventions (the paper's): before compensation an output in µm against an
input in V, after compensation against its reference y_ref in µm; time in s;
shares and shrinkage in %.
"""

from __future__ import annotations

import contextlib
import io
from dataclasses import dataclass
from collections.abc import Iterator, Sequence
from typing import Any

import numpy as np
from numpy.typing import NDArray

from .formats.blind import BlindResult
from .formats.gap import Gap
from .formats.metrics import Metrics
from .formats.recording import Experiment, Recording

FloatArray = NDArray[np.float64]

#: Most points drawn per line (block means of the samples): the loops and scans keep their shape, the SVG
#: stays small.
MAX_POINTS = 1500
#: Compensators in the order (and colours) they are drawn; others follow in name order, in grey.
COMPENSATOR_COLOURS = {"linear": "#7f7f7f", "inverse-d": "#9467bd", "bouc-wen": "#1f77b4", "augmented": "#d62728"}
BEFORE_COLOUR = "#2ca02c"
REFERENCE_COLOUR = "black"
#: The SVG settings that make the bytes reproducible (ids hashed from this salt, text as paths).
SVG_RC: dict[str, Any] = {"svg.hashsalt": "mbwpipe", "svg.fonttype": "path", "font.size": 8.0, "axes.titlesize": 8.0,
          "axes.labelsize": 8.0, "legend.fontsize": 7.0, "xtick.labelsize": 7.0, "ytick.labelsize": 7.0,
          "axes.formatter.useoffset": False, "figure.dpi": 100.0}
SVG_METADATA = {"Date": None, "Creator": "mbwpipe"}  # no date, no version: the same bytes on every run


@contextlib.contextmanager
def _style() -> Iterator[None]:
    """matplotlib's default style plus :data:`SVG_RC` inside the block; the caller's settings restored after."""
    import matplotlib as mpl

    with mpl.rc_context():
        mpl.rcdefaults()  # ignores the user's matplotlibrc: the same bytes on every machine
        rc: Any = mpl.rcParams  # its typed keys are literals
        rc.update(SVG_RC)
        yield


def _new_figure(width_in: float, height_in: float) -> Any:
    """A figure on its own Agg canvas (never pyplot, never a display), laid out by :func:`_grid`.

    No layout engine: matplotlib's constrained layout solves for the margins with results that differ in
    their last bits from one render to the next, and the SVG's clip ids hash those bits.
    """
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    fig = Figure(figsize=(width_in, height_in))
    FigureCanvasAgg(fig)
    return fig


@dataclass(frozen=True)
class _Margins:
    """A grid's margins and gaps between panels, in inches."""

    left: float = 0.6
    right: float = 0.15
    bottom: float = 0.45
    top: float = 0.45
    wgap: float = 0.6
    hgap: float = 0.6


def _grid(container: Any, size_in: tuple[float, float], rows: int, cols: int, margins: _Margins, *,
          width_ratios: Sequence[float] | None = None) -> Any:
    """A GridSpec of ``rows`` by ``cols`` panels in ``container`` (a figure or subfigure of ``size_in`` inches)."""
    w, h = size_in
    m = margins
    aw = max((w - m.left - m.right - m.wgap * (cols - 1)) / cols, 0.1)
    ah = max((h - m.top - m.bottom - m.hgap * (rows - 1)) / rows, 0.1)
    return container.add_gridspec(rows, cols, left=m.left / w, right=1 - m.right / w, bottom=m.bottom / h,
                                  top=1 - m.top / h, wspace=m.wgap / aw, hspace=m.hgap / ah,
                                  width_ratios=width_ratios)


def _svg(fig: Any) -> bytes:
    """The figure's SVG bytes (no date, no version)."""
    buf = io.BytesIO()
    fig.savefig(buf, format="svg", metadata=SVG_METADATA)
    return buf.getvalue()


@dataclass(frozen=True)
class _Drawn:
    """An experiment as drawn: the means of blocks of consecutive samples (t in s, U in V, Y and R in µm)."""

    t: FloatArray
    U: FloatArray
    Y: FloatArray
    R: FloatArray | None


def _drawn(e: Experiment, max_points: int = MAX_POINTS) -> _Drawn:
    """``e`` in at most ``max_points`` points, each the mean of a block of consecutive samples.

    The block means keep a loop's shape (a block spans a few ms of a slow
    triangle) and average the sensor noise, so that a coupling loop of a few
    tens of nm stays visible where every k-th sample would show the noise.
    """
    n = e.t.size
    k = max(1, -(-n // max_points))
    if k == 1:
        return _Drawn(e.t, e.U, e.Y, e.R)
    starts = np.arange(0, n, k)
    counts = np.diff(np.append(starts, n)).astype(np.float64)

    def mean(a: FloatArray) -> FloatArray:
        sums = np.add.reduceat(np.asarray(a, dtype=np.float64), starts, axis=0)
        return sums / (counts if sums.ndim == 1 else counts[:, None])

    return _Drawn(mean(e.t), mean(e.U), mean(e.Y), None if e.R is None else mean(e.R))


def _colour(comp: str) -> str:
    return COMPENSATOR_COLOURS.get(comp, "#8c564b")


def _ordered(comps: Sequence[str]) -> list[str]:
    """Compensators in :data:`COMPENSATOR_COLOURS` order, then the others by name."""
    known = [c for c in COMPENSATOR_COLOURS if c in comps]
    return known + sorted(set(comps) - set(known))


def _open_loop(recordings: Sequence[Recording], name: str) -> Experiment | None:
    """The first open-loop experiment (no reference) called ``name``."""
    for rec in recordings:
        for e in rec.experiments:
            if e.R is None and e.name == name:
                return e
    return None


def _run(recordings: Sequence[Recording], *, name: str | None = None, compensator: str,
         reference: str | None = None) -> Experiment | None:
    """The first run of ``compensator`` called ``name`` or following ``reference`` (as evaluate names them)."""
    for rec in recordings:
        for e in rec.experiments:
            if e.R is None or str(e.info.get("compensator", "unknown")) != compensator:
                continue
            if (name is not None and e.name == name) or (
                    reference is not None and str(e.info.get("reference", e.name)) == reference):
                return e
    return None


def _pct(v: float | None, digits: int = 1) -> str:
    return "–" if v is None else f"{v:.{digits}f} %"


def _loop_grid(sub: Any, size_in: tuple[float, float], m: Metrics, recordings: Sequence[Recording], *,
               before: bool) -> None:
    """Draw the loops before (``before``) or after compensation in ``sub``: outputs by inputs (references)."""
    outs = m.outputs
    ins = m.inputs if before else m.outputs
    # (compensator, its section): the open loop, or every compensator but the linear baseline (which keeps the
    # open loop's shape) unless it is the only one
    after = m.after or {}
    comps = [c for c in _ordered(list(after)) if c != "linear"] or ["linear"]
    states: list[tuple[str | None, dict[str, Any]]] = [(None, m.before or {})] if before else [
        (c, after[c]) for c in comps]
    gs = _grid(sub, size_in, len(outs), len(ins), _Margins(left=0.75, right=0.1, top=0.55, wgap=0.8, hgap=0.6))
    for j, xin in enumerate(ins):
        for i, yout in enumerate(outs):
            ax = sub.add_subplot(gs[i, j])
            direct = i == j
            notes = []
            for comp, block in states:
                cell = block.get("hysteresis", {}).get(yout) if direct else block.get("coupling", {}).get(
                    f"{yout}<-{xin}")
                e = None
                if cell is not None and cell.get("experiment") is not None:
                    e = (_open_loop(recordings, cell["experiment"]) if comp is None else
                         _run(recordings, name=cell["experiment"], compensator=comp))
                if e is None or cell is None:
                    continue
                d = _drawn(e)
                x = d.U[:, j] if comp is None else d.R[:, j]  # type: ignore[index]
                col = BEFORE_COLOUR if comp is None else _colour(comp)
                ax.plot(x, d.Y[:, i], lw=0.8, color=col)
                notes.append((("h/H " if direct else "H_cpl/H ") + _pct(cell.get("ratio_pct"), 2 - before)
                              + ("" if comp is None else f" {comp}"), col))
            for q, (text, col) in enumerate(notes):
                ax.text(0.03, 0.96 - 0.11 * q, text, transform=ax.transAxes, va="top", ha="left", fontsize=6.5,
                        color=col, bbox={"facecolor": "white", "alpha": 0.7, "edgecolor": "none", "pad": 0.5})
            ax.set_title(f"{yout} against U_{xin}" if before else f"{yout} against {xin}_ref")
            ax.grid(True, lw=0.3, alpha=0.5)
            ax.set_xlabel(f"U_{xin} (V)" if before else f"{xin}_ref (µm)")
            ax.set_ylabel(f"{yout} (µm)")


def loops_svg(m: Metrics, recordings: Sequence[Recording]) -> bytes | None:
    """The direct and coupling loops before and after compensation (the paper's Fig. 6 and 9).

    Left, before compensation: output y_i (µm) against input U_j (V), the
    external loop evaluate measured (outputs in rows, inputs in columns).
    Right, after compensation: y_i (µm) against the reference y_ref_j (µm) of
    the run moving axis j alone, one colour per compensator (the linear
    baseline only when it is the only one: it keeps the open loop's shape).
    Every panel has its own y-scale, so that small coupling loops stay
    readable, and writes its h/H or H_cpl/H (Table I).

    Parameters
    ----------
    m : Metrics
        The evaluation; its ``before`` and ``after`` sections name the experiments.
    recordings : sequence of Recording
        The recordings and run logs it evaluated (the experiments are looked up by name).

    Returns
    -------
    bytes or None
        The SVG, or None without ``before`` and ``after`` sections.
    """
    states = ([True] if m.before else []) + ([False] if m.after else [])
    if not states:
        return None
    n = len(m.outputs)
    widths = [len(m.inputs) if before else n for before in states]
    height = 2.1 * n + 0.6
    with _style():
        fig = _new_figure(2.4 * sum(widths), height)
        subs = fig.subfigures(1, len(states), squeeze=False, width_ratios=widths, wspace=0.0)[0]
        for sub, before, cols in zip(subs, states, widths):
            _loop_grid(sub, (2.4 * cols, height), m, recordings, before=before)
            what = ("before compensation", "each output against each input", "µm against V") if before else (
                "after compensation", "each output against each reference", "µm against µm")
            # a one- or two-column grid (a single actuator) is too narrow for the whole sentence
            sub.suptitle(f"{what[0]}: {what[1]} ({what[2]})" if cols >= 3 else f"{what[0]} ({what[2]})", fontsize=9)
        return _svg(fig)


def _moving(e: Experiment) -> list[int]:
    assert e.R is not None
    return [i for i in range(e.R.shape[1]) if np.ptp(e.R[:, i]) > 1e-9]


def _scan_panels(axs: dict[str, Any], runs: dict[str, Experiment], outputs: Sequence[str], *,
                 time_series: bool) -> list[Any]:
    """The scan (second moving axis against the first, µm), optionally each axis against time, and the errors.

    Returns the lines to name in a legend (the reference, then each compensator).
    """
    drawn = {c: _drawn(e) for c, e in runs.items()}
    first = next(iter(runs.values()))
    mv = _moving(first)
    a, b = (mv + mv)[:2] if mv else (0, min(1, len(outputs) - 1))
    ref = drawn[next(iter(runs))]
    R = ref.R
    assert R is not None
    ax = axs["scan"]
    handles = []
    for comp, d in drawn.items():
        handles += ax.plot(d.Y[:, a], d.Y[:, b], lw=0.8, color=_colour(comp), label=comp)
    # the reference on top, thin and dashed: visible where a compensator follows it
    handles = ax.plot(R[:, a], R[:, b], lw=0.6, ls="--", color=REFERENCE_COLOUR, alpha=0.8,
                      label="reference") + handles
    ax.set_xlabel(f"{outputs[a]} (µm)")
    ax.set_ylabel(f"{outputs[b]} (µm)")
    ax.set_title(f"scan: {outputs[b]} against {outputs[a]}")
    ax.set_aspect("equal", adjustable="datalim")
    for q, i in enumerate((a, b)):
        if time_series:
            axt = axs[f"t{q}"]
            for comp, d in drawn.items():
                axt.plot(d.t - d.t[0], d.Y[:, i], lw=0.8, color=_colour(comp))
            axt.plot(ref.t - ref.t[0], R[:, i], lw=0.7, ls="--", color=REFERENCE_COLOUR)
            axt.set_ylabel(f"{outputs[i]} (µm)")
            axt.set_xlabel("t (s)")
            axt.set_title(f"{outputs[i]} against time")
        axe = axs[f"e{q}"]
        for comp, d in drawn.items():
            assert d.R is not None
            axe.plot(d.t - d.t[0], d.Y[:, i] - d.R[:, i], lw=0.7, color=_colour(comp))
        axe.axhline(0.0, color="black", lw=0.4)
        axe.set_ylabel(f"{outputs[i]} − {outputs[i]}_ref (µm)")
        axe.set_xlabel("t (s)")
        axe.set_title(f"tracking error on {outputs[i]}")
    for axx in axs.values():
        axx.grid(True, lw=0.3, alpha=0.5)
    return handles


def _runs_of(m: Metrics, recordings: Sequence[Recording], reference: str) -> dict[str, Experiment]:
    """The runs of ``reference`` per compensator, in drawing order."""
    comps = _ordered(list(((m.tracking or {}).get(reference) or {}).keys()))
    runs = {c: _run(recordings, reference=reference, compensator=c) for c in comps}
    return {c: e for c, e in runs.items() if e is not None}


def lissajous_svg(m: Metrics, recordings: Sequence[Recording], *, reference: str = "lissajous") -> bytes | None:
    """The Lissajous scan against its reference, per compensator with the linear baseline (the paper's Fig. 10).

    Panels: (b) the scan, y against x (µm); (a) x and y against time (µm, s);
    (c) the tracking errors x − x_ref and y − y_ref against time (µm, s).

    Parameters
    ----------
    m : Metrics
        The evaluation; its ``tracking`` section names the references and compensators.
    recordings : sequence of Recording
        The run logs it evaluated.
    reference : str, optional
        The reference drawn (a key of ``m.tracking``).

    Returns
    -------
    bytes or None
        The SVG, or None without a run of ``reference``.
    """
    runs = _runs_of(m, recordings, reference)
    if not runs:
        return None
    with _style():
        size = (11.0, 5.6)
        fig = _new_figure(*size)
        gs = _grid(fig, size, 2, 3, _Margins(bottom=0.85, top=0.55, wgap=0.8, hgap=0.65), width_ratios=[1.3, 1.0, 1.0])
        axs = {"scan": fig.add_subplot(gs[:, 0])}
        axs |= {f"{kind}{q}": fig.add_subplot(gs[q, c]) for c, kind in ((1, "t"), (2, "e")) for q in (0, 1)}
        handles = _scan_panels(axs, runs, m.outputs, time_series=True)
        fig.legend(handles=handles, loc="lower center", bbox_to_anchor=(0.5, 0.0), ncol=len(handles))
        fig.suptitle(f"{reference}: the scan against its reference, with each compensator", fontsize=9)
        return _svg(fig)


FAST_REFERENCES = ("lissajous_fast", "raster_fast")


def fast_tracking_svg(m: Metrics, recordings: Sequence[Recording]) -> bytes | None:
    """The tracking at scan rates (references :data:`FAST_REFERENCES`), one row per reference present.

    Each row: the scan against its reference (µm) and the tracking error of
    its two moving axes against time (µm, s), one colour per compensator.

    Parameters
    ----------
    m : Metrics
        The evaluation; its ``tracking`` section names the references and compensators.
    recordings : sequence of Recording
        The run logs it evaluated.

    Returns
    -------
    bytes or None
        The SVG, or None without a run of any fast reference.
    """
    present = {ref: runs for ref in FAST_REFERENCES if (runs := _runs_of(m, recordings, ref))}
    if not present:
        return None
    with _style():
        size = (11.5, 3.4)
        fig = _new_figure(size[0], size[1] * len(present))
        rows = fig.subfigures(len(present), 1, squeeze=False, hspace=0.0)[:, 0]
        for row, (ref, runs) in zip(rows, present.items()):
            gs = _grid(row, size, 1, 3, _Margins(right=1.35, top=0.5, wgap=0.8), width_ratios=[1.0, 1.3, 1.3])
            axs = {"scan": row.add_subplot(gs[0, 0]), "e0": row.add_subplot(gs[0, 1]), "e1": row.add_subplot(gs[0, 2])}
            handles = _scan_panels(axs, runs, m.outputs, time_series=False)
            row.legend(handles=handles, loc="upper right", bbox_to_anchor=(1.0, 1.0 - 0.5 / size[1]))
            row.suptitle(f"{ref}: the scan against its reference, with each compensator", fontsize=9)
        return _svg(fig)


def residual_svg(g: Gap) -> bytes | None:
    """The classical model's residual by transfer and segment class (a heat map, the diagnosis's *where*).

    Colour: RMS over the output's noise floor (log scale); each cell writes
    the RMS in µm.

    Parameters
    ----------
    g : Gap
        The diagnosis; its ``where.segments`` holds the figures.

    Returns
    -------
    bytes or None
        The SVG, or None without segments.
    """
    seg = g.where.get("segments") or {}
    if not seg:
        return None
    from matplotlib.colors import LogNorm
    from matplotlib.ticker import NullFormatter, ScalarFormatter

    keys = list(seg)
    classes: list[str] = []
    for cells in seg.values():
        classes += [c for c in cells if c not in classes]
    over = np.full((len(keys), len(classes)), np.nan)
    rms = np.full_like(over, np.nan)
    for r, key in enumerate(keys):
        for c, cls in enumerate(classes):
            if cls in seg[key]:
                over[r, c] = seg[key][cls]["rms_over_noise"]
                rms[r, c] = seg[key][cls]["rms_um"]
    finite = over[np.isfinite(over) & (over > 0)]
    lo, hi = (float(finite.min()), float(finite.max())) if finite.size else (1.0, 10.0)
    with _style():
        # at least 1.6 in of map (the axis and colour-bar labels), and room for the longest row label
        left = max(0.85, 0.35 + 0.06 * max(len(k) for k in keys))
        size = (1.35 + left + 0.85 * len(classes), 1.4 + max(0.2 + 0.3 * len(keys), 1.6))
        fig = _new_figure(*size)
        main = 0.85 * len(classes)
        gs = _grid(fig, size, 1, 2, _Margins(left=left, right=0.75, bottom=1.05, top=0.35, wgap=0.15),
                   width_ratios=[main, 0.12])
        ax = fig.add_subplot(gs[0, 0])
        im = ax.imshow(np.where(over > 0, over, np.nan), cmap="viridis", aspect="auto",
                       norm=LogNorm(vmin=min(lo, 1.0), vmax=max(hi, 1.0 + 1e-9)))
        for r in range(len(keys)):
            for c in range(len(classes)):
                if np.isfinite(rms[r, c]):
                    light = np.log(max(over[r, c], 1e-12) / min(lo, 1.0)) < 0.6 * np.log(max(hi, 1.0 + 1e-9)
                                                                                        / min(lo, 1.0))
                    ax.text(c, r, f"{rms[r, c]:.3f}", ha="center", va="center", fontsize=6.5,
                            color="white" if light else "black")
        ax.set_xticks(range(len(classes)), classes, rotation=30, ha="right")
        ax.set_yticks(range(len(keys)), keys)
        ax.set_xlabel("segment class")
        ax.set_ylabel("transfer output<-input")
        ax.set_title("classical model's residual: RMS in µm (cells), in noise floors (colour)")
        ax.set_facecolor("#eeeeee")  # no samples of that class
        cb = fig.colorbar(im, cax=fig.add_subplot(gs[0, 1]), label="residual RMS / noise floor")
        vmin, vmax = min(lo, 1.0), max(hi, 1.0 + 1e-9)
        cb.set_ticks([v for v in (1, 2, 5, 10, 20, 50, 100, 200, 500, 1000, 2000, 5000) if vmin <= v <= vmax])
        cb.ax.yaxis.set_major_formatter(ScalarFormatter())
        cb.ax.yaxis.set_minor_formatter(NullFormatter())
        return _svg(fig)


def attribution_svg(g: Gap) -> bytes | None:
    """The share of the gap each found effect accounts for, and the held-out RMS before and after them.

    Left: each effect's share of the classical model's excess residual power
    over the noise floor and the share remaining (%; shares of an attribution
    by Shapley values can be negative).  Right: the held-out RMS per output
    before and after the chosen effects, with the noise floor (µm).

    Parameters
    ----------
    g : Gap
        The diagnosis; its ``attribution`` and ``heldout`` sections hold the figures.

    Returns
    -------
    bytes or None
        The SVG, or None without an attribution (a version-1 file) or without shares.
    """
    att = g.attribution or {}
    shares = att.get("shares") or {}
    if not shares:
        return None
    h = g.heldout
    names = list(shares) + ["remaining"]
    vals = [100.0 * float(v) for v in shares.values()] + [100.0 * float(att.get("remaining_share", 0.0))]
    with _style():
        size = (9.5, max(2.8, 1.1 + 0.38 * len(names)))
        fig = _new_figure(*size)
        gs = _grid(fig, size, 1, 2, _Margins(left=0.9, right=0.15, bottom=0.5, top=0.35, wgap=0.9),
                   width_ratios=[1.2, 1.0])
        ax, axh = fig.add_subplot(gs[0, 0]), fig.add_subplot(gs[0, 1])
        ypos = np.arange(len(names))[::-1]
        ax.barh(ypos, vals, color=["#1f77b4"] * len(shares) + ["#bbbbbb"], height=0.6)
        for y, v in zip(ypos, vals):
            ax.text(v, y, f" {v:.0f} % ", va="center", ha="left" if v >= 0 else "right", fontsize=7)
        ax.axvline(0.0, color="black", lw=0.6)
        ax.set_yticks(ypos, names)
        ax.set_xlabel("share of the classical model's excess residual power (%)")
        ax.set_title("the gap attributed to each found effect")
        ax.margins(x=0.15)
        outs = [o for o in g.outputs if o in h.get("rms_before_um", {})]
        x = np.arange(len(outs))
        before = [h["rms_before_um"][o] for o in outs]
        after = [h["rms_after_um"][o] for o in outs]
        axh.bar(x - 0.2, before, width=0.4, color="#7f7f7f", label="classical model")
        axh.bar(x + 0.2, after, width=0.4, color="#d62728", label="with the chosen effects")
        nf = h.get("noise_floor_um") or g.where.get("noise_floor_um") or {}
        for q, o in enumerate(outs):
            if o in nf:
                axh.hlines(nf[o], q - 0.45, q + 0.45, colors="black", linestyles="--", lw=0.8,
                           label="noise floor" if q == 0 else None)
        axh.set_xticks(x, outs)
        axh.set_xlabel("output")
        axh.set_ylabel("held-out RMS (µm)")
        axh.set_title("held-out residual before and after")
        axh.legend(loc="upper right")
        axh.grid(True, axis="y", lw=0.3, alpha=0.5)
        return _svg(fig)


def confusion_svg(b: BlindResult) -> bytes | None:
    """The blind check's confusion matrix: trials by hidden effect (rows) and dominant verdict (columns).

    Parameters
    ----------
    b : BlindResult
        The blind check; its ``score.confusion`` holds the counts.

    Returns
    -------
    bytes or None
        The SVG (a heat map with the counts), or None without a confusion matrix.
    """
    conf = b.score.get("confusion") or {}
    if not conf:
        return None
    rows = list(conf)
    cols = list(next(iter(conf.values())))
    counts = np.array([[int(conf[r].get(c, 0)) for c in cols] for r in rows], dtype=float)
    top = max(float(counts.max()), 1.0)
    with _style():
        size = (1.4 + 0.75 * len(cols), 1.5 + 0.4 * len(rows))
        fig = _new_figure(*size)
        ax = fig.add_subplot(_grid(fig, size, 1, 1, _Margins(left=1.05, right=0.2, bottom=1.0, top=0.35))[0, 0])
        ax.imshow(counts, cmap="Blues", vmin=0.0, vmax=top, aspect="auto")
        for r in range(len(rows)):
            for c in range(len(cols)):
                v = int(counts[r, c])
                ax.text(c, r, str(v), ha="center", va="center", fontsize=8,
                        color="white" if v > 0.6 * top else ("black" if v else "#999999"),
                        fontweight="bold" if rows[r] == cols[c] else "normal")
        ax.set_xticks(range(len(cols)), cols, rotation=30, ha="right")
        ax.set_yticks(range(len(rows)), rows)
        ax.set_xlabel("dominant verdict")
        ax.set_ylabel("hidden effect (truth)")
        ax.set_title("trials with at most one hidden effect (counts)")
        return _svg(fig)


def shrinkage_svg(b: BlindResult) -> bytes | None:
    """The distribution of the held-out shrinkage per hidden effect: of the RMS and of the excess over the noise.

    A box (quartiles, whiskers to 1.5 interquartile ranges) and every trial's
    value per effect class, on the axes of that effect, in %.

    Parameters
    ----------
    b : BlindResult
        The blind check; its ``trials`` hold the shrinkage per hidden effect.

    Returns
    -------
    bytes or None
        The SVG, or None when no trial has a shrinkage.
    """
    panels = [(key, title) for key, title in (("heldout_shrinkage", "of the RMS"),
                                              ("heldout_excess_shrinkage", "of the excess over the noise floor"))
              if any(tr.get(key) for tr in b.trials)]
    if not panels:
        return None
    found = {e for tr in b.trials for key, _ in panels for e in (tr.get(key) or {})}
    effects = [e for e in b.score.get("per_effect", {}) if e in found] + sorted(
        found - set(b.score.get("per_effect", {})))
    with _style():
        size = (1.0 + 3.2 * len(panels) * max(1.0, len(effects) / 4), 3.5)
        fig = _new_figure(*size)
        gs = _grid(fig, size, 1, len(panels), _Margins(left=0.65, bottom=0.75, top=0.35, wgap=0.3))
        axs = [fig.add_subplot(gs[0, 0])]
        axs += [fig.add_subplot(gs[0, q], sharey=axs[0]) for q in range(1, len(panels))]
        for ax, (key, title) in zip(axs, panels):
            data = [[100.0 * float(v) for tr in b.trials if (v := (tr.get(key) or {}).get(e)) is not None]
                    for e in effects]
            pos = [q for q, d in enumerate(data) if d]
            ax.boxplot([data[q] for q in pos], positions=pos, widths=0.55, showfliers=False,
                       medianprops={"color": "#d62728"})
            for q in pos:  # each trial, spread over the box's width in a fixed order (no random jitter)
                xs = q + np.linspace(-0.18, 0.18, len(data[q])) if len(data[q]) > 1 else [q]
                ax.plot(xs, data[q], "o", ms=2.5, color="#1f77b4", alpha=0.7)
            ax.set_xticks(range(len(effects)), [f"{e}\n(n={len(d)})" for e, d in zip(effects, data)])
            ax.set_xlim(-0.6, len(effects) - 0.4)
            ax.axhline(0.0, color="black", lw=0.5)
            ax.set_title(f"held-out shrinkage {title}")
            ax.set_xlabel("hidden effect")
            ax.grid(True, axis="y", lw=0.3, alpha=0.5)
        axs[0].set_ylabel("shrinkage on the effect's axes (%)")
        for ax in axs[1:]:
            ax.tick_params(labelleft=False)
        return _svg(fig)
