"""Reports for people: the Markdown account of each result file (metrics, diagnosis, blind check, sweep).

Each ``*_markdown`` function takes the result as its file format's dataclass
and returns Markdown text; the figures are those of the file, formatted,
nothing new is computed here.  Each ``*_report`` function returns the files
of a report: its Markdown and the SVG figures it links (:mod:`mbwpipe.figures`),
named by the report's stem (``report.md`` -> ``report_loops.svg``) and
linked relatively, for the caller to write together.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping, Sequence
from pathlib import Path
from typing import Any

import json

from .formats.blind import BlindResult, blind_document
from .formats.gap import Gap, gap_document
from .formats.metrics import PAPER_SOURCE, Metrics, metrics_document
from .formats.sweep import SweepResult, sweep_document
from .formats.recording import Recording

#: A report's files: its Markdown first, then its figures, each (path, bytes).
ReportFiles = list[tuple[Path, bytes]]


def figure_path(report: str | Path, name: str) -> Path:
    """The file of figure ``name`` of a report: beside it, named by its stem (``a/report.md`` -> ``a/report_loops.svg``).

    Parameters
    ----------
    report : str or Path
        The report's Markdown file.
    name : str
        The figure's name (``loops``, ``lissajous`` ...).

    Returns
    -------
    Path
        The SVG file.
    """
    p = Path(report)
    return p.with_name(f"{p.stem}_{name}.svg")


def _link(target: str) -> str:
    """A Markdown link target: in angle brackets where the name has spaces or parentheses."""
    return f"<{target}>" if any(c in target for c in " ()<>") else target


def _figure_files(report: str | Path, renders: Sequence[tuple[str, Callable[[], bytes | None]]]
                  ) -> tuple[dict[str, str], ReportFiles]:
    """Render each figure; the relative link of each one drawn (by name) and the files."""
    links: dict[str, str] = {}
    files: ReportFiles = []
    for name, render in renders:
        svg = render()
        if svg is not None:
            path = figure_path(report, name)
            links[name] = _link(path.name)
            files.append((path, svg))
    return links, files


def _image(links: Mapping[str, str], name: str, alt: str, caption: str) -> list[str]:
    """The Markdown lines of figure ``name`` (none when it was not drawn)."""
    if name not in links:
        return []
    return [f"![{alt}]({links[name]})", "", caption, ""]


def _f(v: float | None, fmt: str = "{:.2f}") -> str:
    return "–" if v is None else fmt.format(v)


def metrics_markdown(m: Metrics, *, title: str = "mbwpipe evaluation", figures: Mapping[str, str] | None = None
                     ) -> str:
    """The evaluation for a person: Table I side by side with the paper, loops, tracking errors, loop closure.

    Parameters
    ----------
    m : Metrics
        The figures of :func:`mbwpipe.evaluate.evaluate`.
    title : str
        The report's heading.
    figures : mapping of str to str, optional
        Relative links of the SVG figures drawn, by name (``loops``, ``lissajous``, ``fast``), as
        :func:`metrics_report` makes them; None: a report without figures.

    Returns
    -------
    str
        Markdown text.
    """
    metrics = metrics_document(m)
    L = [f"# {title}", ""]
    if "table1" in metrics:
        L += ["## Table I: hysteresis and coupling amplitudes (%)", "",
              f"Paper: {PAPER_SOURCE}. Ours: this run's recordings, compensator `bouc-wen`.", "",
              "| measure | transfer | paper before | ours before | Δ (pp) | paper after | ours after | Δ (pp) "
              "| ours after, 0.1 µm | ours after, augmented |",
              "|---|---|---:|---:|---:|---:|---:|---:|---:|---:|"]
        for r in metrics["table1"]:
            L.append(f"| {r['measure']} | {r['transfer']} | {r['paper_before_pct']:.1f} | {_f(r['ours_before_pct'])} | "
                     f"{_f(r['diff_before_pp'], '{:+.2f}')} | {r['paper_after_pct']:.1f} | "
                     f"{_f(r['ours_after_pct'])} | {_f(r['diff_after_pp'], '{:+.2f}')} | "
                     f"{_f(r['ours_after_at_paper_resolution_pct'], '{:.1f}')} | "
                     f"{_f(r.get('ours_after_augmented_pct'))} |")
        L += ["", "Column *0.1 µm* rounds h, H_cpl and H to 0.1 µm as the paper prints them (its 0.0 entries "
              "mean below 0.05 µm); *augmented* is the compensator with the diagnosed effects (mbwpipe "
              "diagnose), beyond the paper.", ""]
    links = figures or {}
    if "loops" in links:
        L += ["## Loops before and after compensation (the paper's Fig. 6 and 9)", ""]
        L += _image(links, "loops", "Direct and coupling loops before and after compensation",
                    "Left: each output (µm) against each input (V), open loop, the external loops measured above. "
                    "Right: each output (µm) against each reference (µm), one run per moving axis and compensator "
                    "(the linear baseline left out: it keeps the open loop's shape). Each panel has its own scale "
                    "and writes its h/H or H_cpl/H; points are means of consecutive samples.")
    for label, block in [("before compensation", metrics.get("before"))] + [
            (f"after compensation: `{c}`", b) for c, b in metrics.get("after", {}).items()]:
        if not block:
            continue
        L += [f"## Loops {label}", "", "| transfer | h or H_cpl (µm) | H (µm) | ratio (%) |", "|---|---:|---:|---:|"]
        for out, v in block["hysteresis"].items():
            L.append(f"| hysteresis {out} | {_f(v['h_um'], '{:.3f}')} | {_f(v['H_um'], '{:.3f}')} | "
                     f"{_f(v['ratio_pct'])} |")
        for key, v in block["coupling"].items():
            L.append(f"| coupling {key} | {_f(v['H_cpl_um'], '{:.3f}')} | {_f(v['H_um'], '{:.3f}')} | "
                     f"{_f(v['ratio_pct'])} |")
        L.append("")
    if "tracking" in metrics:
        L += ["## Tracking error (y - y_ref)", "",
              "| reference | compensator | axis | RMS (µm) | RMS (% of range) | max (µm) | max (% of range) |",
              "|---|---|---|---:|---:|---:|---:|"]
        for ref, comps in metrics["tracking"].items():
            for comp, axes in comps.items():
                for ax, v in axes.items():
                    L.append(f"| {ref} | {comp} | {ax} | {v['rms_um']:.4f} | {_f(v['rms_pct'], '{:.3f}')} | "
                             f"{v['max_um']:.4f} | {_f(v['max_pct'], '{:.3f}')} |")
        L.append("")
    if "tracking" in metrics:
        L += _tracking_by_compensator(metrics["tracking"])
    if "lissajous" in links:
        L += ["## The Lissajous scan (the paper's Fig. 10)", ""]
        L += _image(links, "lissajous", "Lissajous scan against its reference, per compensator",
                    "The scan y against x (µm), each axis against time and the tracking error against time "
                    "(µm, s), per compensator, with the linear feedforward baseline; the reference dashed.")
    if "fast" in links:
        L += ["## Tracking at scan rates", ""]
        L += _image(links, "fast", "Fast Lissajous and raster scans against their references, per compensator",
                    "One row per fast reference: the scan (µm) and the tracking error on each moving axis "
                    "against time (µm, s), per compensator.")
    if "loop_closure" in metrics:
        L += ["## Closing the algebraic loop U -> H(U) -> U", "",
              "Model tracking error (plant = model, no noise) of the two ways to close the loop:", "",
              "| reference | exact: RMS / max (µm) | previous-step state: RMS / max (µm) |", "|---|---:|---:|"]
        for ref, v in metrics["loop_closure"].items():
            L.append(f"| {ref} | {v['exact_model_rms_um']:.2e} / {v['exact_model_max_um']:.2e} | "
                     f"{v['previous_model_rms_um']:.2e} / {v['previous_model_max_um']:.2e} |")
        L.append("")
    sat = {k: v for k, v in metrics.get("saturated_samples", {}).items() if v}
    L += ["## Amplifier saturation", "", (", ".join(f"{k}: {v} samples" for k, v in sat.items())
                                          if sat else "No command reached the amplifier limits."), ""]
    return "\n".join(L)


COMPENSATOR_ORDER = ("linear", "inverse-d", "bouc-wen", "augmented")


def _tracking_by_compensator(tracking: dict[str, Any]) -> list[str]:
    """Lines of the tracking RMS (% of range) side by side per compensator, each reference and moving axis."""
    present = [c for c in COMPENSATOR_ORDER if any(c in comps for comps in tracking.values())]
    present += sorted({c for comps in tracking.values() for c in comps} - set(present))
    if len(present) < 2:
        return []
    ratio = "bouc-wen" in present and "augmented" in present
    L = ["## Tracking by compensator (RMS, % of range)", "",
         "The same references run with each compensator (`*_fast`: scan rates, where the bending mode and the "
         "amplifier matter as much as the hysteresis)." + (" The last column is the augmented compensator's "
                                                            "error over the classical one's." if ratio else ""), "",
         "| reference | axis | " + " | ".join(present) + (" | augmented / bouc-wen |" if ratio else " |"),
         "|---|---|" + "---:|" * (len(present) + ratio)]
    for ref, comps in tracking.items():
        axes = next(iter(comps.values()))
        for ax in axes:
            if not any((comps.get(c) or {}).get(ax, {}).get("rms_pct") is not None for c in present):
                continue  # the reference does not move on this axis
            vals = [(comps.get(c) or {}).get(ax, {}).get("rms_pct") for c in present]
            row = f"| {ref} | {ax} | " + " | ".join(_f(v, "{:.3f}") for v in vals) + " |"
            if ratio:
                a, b = comps.get("augmented", {}).get(ax, {}).get("rms_pct"), comps.get("bouc-wen", {}).get(
                    ax, {}).get("rms_pct")
                row += f" {_f(a / b if a is not None and b else None, '{:.2f}')} |"
            L.append(row)
    return L + [""]


def gap_markdown(g: Gap, *, figures: Mapping[str, str] | None = None) -> str:
    """A diagnosis for a person: the verdict, the candidates, the held-out gap, where the residual lies.

    Parameters
    ----------
    g : Gap
        The diagnosis of :func:`mbwpipe.diagnose.diagnose`.
    figures : mapping of str to str, optional
        Relative links of the SVG figures drawn, by name (``attribution``, ``residual``), as
        :func:`gap_report` makes them; None: a report without figures.

    Returns
    -------
    str
        Markdown text.
    """
    report = gap_document(g)
    if g.periodic is not None:
        return _periodic_gap_markdown(report)
    v = report["verdict"]
    h = report["heldout"]
    forms = v.get("forms", {})
    eaxes = v.get("effect_axes", {})
    found = [e for e in v["effects"] if e in forms]
    named = "; ".join(f"`{e}` ({forms[e]}) on {', '.join(eaxes.get(e, [])) or 'no single axis'}" for e in found)
    L = ["# mbwpipe diagnosis: the sim-to-real gap", "",
         f"**Verdict: `{v['effect']}`**" + (f": {named}" if found else ""), "",
         f"Classical model, leave-one-record-out: residual power {v['classical_cv_power_over_noise']:.2f} x the "
         f"noise floor; remaining excess after the chosen effects {v['remaining_excess_power_over_noise']:.2f}.", ""]
    if v.get("structured_remainder"):
        L += ["A structured residual remains beyond the chosen effects.", ""]
    att = report.get("attribution")
    if att and att["shares"]:
        L += ["## The gap attributed", "", att["method"] + ".", "", "| effect | share of the classical excess |",
              "|---|---:|"]
        L += [f"| {e} | {100 * sh:.0f} % |" for e, sh in att["shares"].items()]
        L += [f"| remaining | {100 * att['remaining_share']:.0f} % |", ""]
    links = figures or {}
    L += _image(links, "attribution", "Share of the gap per found effect; held-out RMS before and after",
                "Left: each found effect's share of the classical model's excess residual power over the noise "
                "floor (%). Right: the held-out RMS per output before and after the chosen effects, with the "
                "noise floor (µm).")
    L += ["## Which: candidate effects", "",
          "| candidate | status | best form alone | explained fraction of the excess (alone) | in the model |",
          "|---|---|---|---:|---|"]
    for c, info in report["candidates"].items():
        frac = info.get("explained_fraction")
        L.append(f"| {c} | {info['status']} | {info.get('best_form', '')} | "
                 f"{'' if frac is None else f'{frac:.2f}'} | {info.get('chosen_form', '')} |")
    L += ["", "## How far: held-out gap", "", h["note"] + ".", ""]
    if "split" in h:
        L += [h["split"] + ".", ""]
    excess = "excess_shrinkage" in h  # gap files of version 2 written without the excess over the noise have none
    L += ["| axis | RMS before (µm) | RMS after (µm) | before (% of range) | after (% of range) | shrinkage |"
          + (" excess before (µm) | excess after (µm) | excess shrinkage |" if excess else ""),
          "|---|---:|---:|---:|---:|---:|" + ("---:|---:|---:|" if excess else "")]
    for ax in report["outputs"]:
        L.append(f"| {ax} | {h['rms_before_um'][ax]:.4f} | {h['rms_after_um'][ax]:.4f} | "
                 f"{h['rms_before_pct'][ax]:.3f} | {h['rms_after_pct'][ax]:.3f} | {100 * h['shrinkage'][ax]:.0f} % |"
                 + (f" {h['excess_before_um'][ax]:.4f} | {h['excess_after_um'][ax]:.4f} | "
                    f"{100 * h['excess_shrinkage'][ax]:.0f} % |" if excess else ""))
    o = h["overall"]
    L.append(f"| all | {o['rms_before_um']:.4f} | {o['rms_after_um']:.4f} | | | {100 * o['shrinkage']:.0f} % |"
             + (f" | | {100 * o['excess_shrinkage']:.0f} % |" if excess else ""))
    if excess:
        L += ["", "The excess is the RMS beyond the noise floor (" + ", ".join(
            f"{k} {1000 * x:.1f} nm" for k, x in h["noise_floor_um"].items()) + "), sqrt(max(RMS² − noise², 0)): "
            "the part of the gap a model can close; the RMS shrinkage of a gap near the noise floor is bounded "
            "by the noise."]
    L += ["", f"Held out: {', '.join(h['records'])}.", "", "## Where: residual of the classical model", "",
          "RMS per transfer and segment class, in µm (and in noise floors).", ""]
    for key, cells in report["where"]["segments"].items():
        row = ", ".join(f"{cls} {c['rms_um']:.3f} ({c['rms_over_noise']:.1f})" for cls, c in cells.items())
        L.append(f"- **{key}**: {row}")
    nf = report["where"]["noise_floor_um"]
    L += ["", "Noise floor: " + ", ".join(f"{k} {1000 * x:.1f} nm" for k, x in nf.items()) + ".", ""]
    L += _image(links, "residual", "Classical residual by transfer and segment class",
                "The same as a map: the RMS in µm in each cell, coloured by its ratio to the noise floor "
                "(grey: no samples of that class).")
    if report["augmented"]["effects"]:
        L += ["## Augmented model", "", report["augmented"].get("note", "the chosen effects") + "."]
        fit = report["augmented"].get("refit")
        if fit:
            m = max(int(fit["samples"]), 1)
            L += ["", f"χ² per scored sample (in noise powers): linear start {fit['chi2_linear_start'] / m:.3g}, "
                      f"refitted {fit['chi2'] / m:.3g} ({fit['evaluations']} evaluations, {fit['jacobians']} "
                      f"Jacobians: {fit['message']})."]
        L += ["", "```json"]
        L += [json.dumps(report["augmented"]["effects"], indent=1), "```", ""]
    return "\n".join(L)


def blind_markdown(b: BlindResult, *, figures: Mapping[str, str] | None = None) -> str:
    """A blind check for a person: accuracy, false alarms, shrinkage, confusion matrix, smallest effects.

    Parameters
    ----------
    b : BlindResult
        The result of :func:`mbwpipe.blind.blind`.
    figures : mapping of str to str, optional
        Relative links of the SVG figures drawn, by name (``shrinkage``, ``confusion``), as
        :func:`blind_report` makes them; None: a report without figures.

    Returns
    -------
    str
        Markdown text.
    """
    result = blind_document(b)
    s = result["score"]
    pct = lambda v, n=None: "–" if v is None else f"{100 * v:.0f} %" + ("" if n is None else f" of {n}")

    def est(cell: dict[str, Any], key: str, n: int | None = None) -> str:  # a proportion and its 95 % interval
        ci = cell.get(f"{key}_ci95")
        return pct(cell[key], n) + ("" if ci is None else f" [{100 * ci[0]:.0f}-{100 * ci[1]:.0f} %]")

    L = ["# mbwpipe blind check of the diagnosis", "",
         f"{s['trials']} scenarios (seeds {result['seeds'][0]}-{result['seeds'][1]}), campaign "
         f"`{result['campaign']}`, suite `{result['suite']}`. In brackets: 95 % Wilson score intervals.", "",
         f"- exact set of effects named: {est(s, 'exact_set', s['trials'])}; single effects "
         f"{est(s, 'single_effect_exact', s['n_single_effect'])}, compound "
         f"{est(s, 'compound_exact', s['n_compound'])}",
         f"- false alarms on no effect: {est(s, 'false_alarms_on_none', s['n_none'])}",
         f"- open-set effects given a known name: {est(s, 'open_set_named_known', s['n_open_set'])}"]
    hs = s["heldout_shrinkage"]
    hx = s.get("heldout_excess_shrinkage") or {"median": None, "median_per_effect": {}}
    if hs["median"] is not None:
        L.append(f"- held-out shrinkage on the axes of each hidden effect (RMS): median {100 * hs['median']:.0f} %, "
                 f"quartiles {100 * hs['quartiles'][0]:.0f}-{100 * hs['quartiles'][1]:.0f} %")
    if hx["median"] is not None:
        L.append(f"- the same of the RMS beyond the noise floor (the part of the gap a model can close): median "
                 f"{100 * hx['median']:.0f} %, quartiles {100 * hx['quartiles'][0]:.0f}-"
                 f"{100 * hx['quartiles'][1]:.0f} %")
    L += ["", "## Per effect", "", "| effect | trials | recall | precision | named where absent | held-out shrinkage "
          "(median) | of the excess over the noise (median) |", "|---|---:|---:|---:|---:|---:|---:|"]
    for eff, v in s["per_effect"].items():
        med = hs["median_per_effect"].get(eff)
        L.append(f"| {eff} | {v['trials']} | {est(v, 'recall')} | {est(v, 'precision')} | {v['false_named']} | "
                 f"{pct(med)} | {pct(hx['median_per_effect'].get(eff))} |")
    links = figures or {}
    if "shrinkage" in links:
        L += [""] + _image(links, "shrinkage", "Held-out shrinkage per hidden effect",
                           "The held-out shrinkage on each hidden effect's axes, of the RMS and of the excess over "
                           "the noise floor (%): a box (quartiles) and every trial.")[:-1]
    L += ["", "## Confusion matrix of the trials with at most one hidden effect (rows: truth, columns: dominant "
          "verdict)", ""]
    cols = list(next(iter(s["confusion"].values())).keys())
    L.append("| truth | " + " | ".join(cols) + " |")
    L.append("|---|" + "---:|" * len(cols))
    for t, row in s["confusion"].items():
        L.append(f"| {t} | " + " | ".join(str(row[c]) for c in cols) + " |")
    if "confusion" in links:
        L += [""] + _image(links, "confusion", "Confusion matrix: hidden effect against dominant verdict",
                           "The same counts as a map (rows: hidden effect, columns: dominant verdict).")[:-1]
    L += ["", "## Smallest effect detected", ""]
    for eff, v in s["smallest_detected"].items():
        L.append(f"- {eff}: {v['key']} = {v['value']:.4g} ({v['variant']}, seed {v['seed']})")
    return "\n".join(L) + "\n"


def metrics_report(m: Metrics, report: str | Path, *, recordings: Sequence[Recording],
                   title: str = "mbwpipe evaluation") -> ReportFiles:
    """The evaluation report's files: its Markdown and the figures it links (loops, Lissajous scan, scan rates).

    Parameters
    ----------
    m : Metrics
        The figures of :func:`mbwpipe.evaluate.evaluate`.
    report : str or Path
        The Markdown file; the figures go beside it (:func:`figure_path`).
    recordings : sequence of Recording
        The recordings and run logs ``m`` was evaluated from (the figures draw their experiments).
    title : str, optional
        The report's heading.

    Returns
    -------
    list of (Path, bytes)
        The report, then each figure drawn, for the caller to write together.
    """
    from . import figures

    links, files = _figure_files(report, [("loops", lambda: figures.loops_svg(m, recordings)),
                                          ("lissajous", lambda: figures.lissajous_svg(m, recordings)),
                                          ("fast", lambda: figures.fast_tracking_svg(m, recordings))])
    return [(Path(report), metrics_markdown(m, title=title, figures=links).encode())] + files


def _periodic_gap_markdown(report: dict[str, Any]) -> str:
    """:func:`gap_markdown` of a diagnosis on periodic multisines (:mod:`mbwpipe.diagnose.periodic`)."""
    v, h, per = report["verdict"], report["heldout"], report["periodic"]
    found = [f"`{e}` ({v['forms'][e]}) on {', '.join(v['effect_axes'][e]) or 'no single axis'}" for e in v["effects"]]
    L = ["# mbwpipe diagnosis: the sim-to-real gap on periodic multisines", "",
         f"**Verdict: `{v['effect']}`**" + (f": {'; '.join(found)}" if found else ""), "",
         per["path"][:1].upper() + per["path"][1:] + ".", "",
         f"The {per['model']} model, held out: residual power {v['classical_cv_power_over_noise']:.4g} x the noise "
         f"floor; remaining excess {v['remaining_excess_power_over_noise']:.4g}.", ""]
    if v.get("structured_remainder"):
        L += ["A structured residual remains" + (" beyond the chosen effects." if found else "."), ""]
    L += ["## Which: candidate effects", "", "| candidate | status | best form | explained fraction of the excess "
          "| in the model |", "|---|---|---|---:|---|"]
    for c, info in report["candidates"].items():
        frac = info.get("explained_fraction")
        L.append(f"| {c} | {info['status']} | {info.get('best_form', '')} | "
                 f"{'' if frac is None else f'{frac:.4f}'} | {info.get('chosen_form', '')} |")
    dyn = per.get("dynamics")
    if dyn:
        L += ["", f"The dynamic candidate: {dyn['structure']}, order {dyn['order']}, identified on "
                  f"{', '.join(per['fit_records'])} in {dyn['seconds']:g} s"
              + (f" (stopped short: {dyn['stopped_short']})" if dyn.get("stopped_short") else "") + "."]
    L += ["", "## How far: held-out gap", "", h["note"] + ".", "",
          "| axis | RMS before (µm) | RMS after (µm) | before (% of range) | after (% of range) | shrinkage | "
          "excess shrinkage |", "|---|---:|---:|---:|---:|---:|---:|"]
    for ax in report["outputs"]:
        L.append(f"| {ax} | {h['rms_before_um'][ax]:.4f} | {h['rms_after_um'][ax]:.4f} | "
                 f"{h['rms_before_pct'][ax]:.3f} | {h['rms_after_pct'][ax]:.3f} | {100 * h['shrinkage'][ax]:.0f} % | "
                 f"{100 * h['excess_shrinkage'][ax]:.0f} % |")
    o = h["overall"]
    L += [f"| all | {o['rms_before_um']:.4f} | {o['rms_after_um']:.4f} | | | {100 * o['shrinkage']:.0f} % | "
          f"{100 * o['excess_shrinkage']:.0f} % |", "",
          "Noise floor (from the period-to-period differences): " + ", ".join(
              f"{k} {1000 * x:.1f} nm" for k, x in h["noise_floor_um"].items()) + ".", "",
          f"Held out: {', '.join(h['records'])}.", "", "## What remains", "", per["remainder"]["note"] + ". Power "
          "at the bins no input excites is nonlinear distortion the model misses; at the excited bins, a misfit of "
          "the dynamics or distortion that falls there.", "",
          "| level | output | RMS (µm) | share of the variance | at non-excited bins | excited bins (x noise) | "
          "non-excited bins (x noise) |", "|---|---|---:|---:|---:|---:|---:|"]
    rem = per["remainder"]
    for level, cells in rem["levels"].items():
        for o_, c in cells.items():
            share = c["variance_share"]
            non = c["non_excited_over_noise"]
            ns = c["non_excited_share"]
            L.append(f"| {level} | {o_} | {c['rms_um']:.4f} | {'' if share is None else f'{100 * share:.3g} %'} | "
                     f"{'' if ns is None else f'{100 * ns:.3g} %'} | {c['excited_over_noise']:.3g} | "
                     f"{'' if non is None else f'{non:.3g}'} |")
    L += ["", "Growth with the level (slope of log RMS over log level; 1: a linear misfit): " + ", ".join(
        f"{o_} {'-' if x is None else f'{x:.2f}'}" for o_, x in rem["level_exponent"].items()) + "; structured: "
        + ", ".join(f"{o_} {'yes' if x else 'no'}" for o_, x in rem["structured"].items()) + ".", ""]
    return "\n".join(L)


def gap_report(g: Gap, report: str | Path) -> ReportFiles:
    """The diagnosis report's files: its Markdown and the figures it links (attribution, residual map).

    Parameters
    ----------
    g : Gap
        The diagnosis of :func:`mbwpipe.diagnose.diagnose`.
    report : str or Path
        The Markdown file; the figures go beside it (:func:`figure_path`).

    Returns
    -------
    list of (Path, bytes)
        The report, then each figure drawn, for the caller to write together.
    """
    from . import figures

    if g.periodic is not None:  # no segment classes to map: the report's tables only
        return [(Path(report), gap_markdown(g).encode())]
    links, files = _figure_files(report, [("attribution", lambda: figures.attribution_svg(g)),
                                          ("residual", lambda: figures.residual_svg(g))])
    return [(Path(report), gap_markdown(g, figures=links).encode())] + files


def blind_report(b: BlindResult, report: str | Path) -> ReportFiles:
    """The blind check's report files: its Markdown and the figures it links (shrinkage, confusion matrix).

    Parameters
    ----------
    b : BlindResult
        The result of :func:`mbwpipe.blind.blind`.
    report : str or Path
        The Markdown file; the figures go beside it (:func:`figure_path`).

    Returns
    -------
    list of (Path, bytes)
        The report, then each figure drawn, for the caller to write together.
    """
    from . import figures

    links, files = _figure_files(report, [("shrinkage", lambda: figures.shrinkage_svg(b)),
                                          ("confusion", lambda: figures.confusion_svg(b))])
    return [(Path(report), blind_markdown(b, figures=links).encode())] + files


def sweep_markdown(s: SweepResult) -> str:
    """A compensator's sweep over perturbed plants for a person: per ratio its median and 5-95 % range.

    Parameters
    ----------
    s : SweepResult
        The result of :func:`mbwpipe.sweep.sweep`.

    Returns
    -------
    str
        Markdown text.
    """
    doc = sweep_document(s)
    prov = doc["provenance"]
    src = prov.get("params", "the parameters")
    L = ["# mbwpipe sweep: one parameter file's compensator on perturbed plants", "",
         f"The `{doc['compensator']}` compensator of {src}, built from its unperturbed parameters, on "
         f"{doc['plants']} plants whose D, A, B and Gamma entries are each multiplied by 1 + "
         f"{doc['spread']:g} u, u {doc['distribution']} on [-1, 1] (±{100 * doc['spread']:g} %, seed "
         f"{doc['seed']}); plant surroundings: rig `{doc['rig']}`; references `{doc['reference']}` (one axis "
         "at a time, Table I's \"after\" runs).", "",
         "## Table I after compensation, over the plants (%)", "",
         "| measure | transfer | unperturbed | median | 5 % | 95 % | min | max | plants |",
         "|---|---|---:|---:|---:|---:|---:|---:|---:|"]
    for group, cells in doc["summary"].items():
        for key, v in cells.items():
            L.append(f"| {group} | {key} | {_f(v['nominal'])} | {_f(v['median'])} | {_f(v['p5'])} | "
                     f"{_f(v['p95'])} | {_f(v['min'])} | {_f(v['max'])} | {v['n']} |")
    L += ["", "h/H of each direct transfer and H_cpl/H of each coupling as `mbwpipe evaluate` computes them "
          "(paper Sec. VI-C); 5 % and 95 % are percentiles over the plants (linear interpolation)."]
    return "\n".join(L) + "\n"
