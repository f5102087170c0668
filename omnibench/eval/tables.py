"""The paper's three tables regenerated from the leaderboards, paper rows beside measured rows.

Tables (paper §IV): ``main`` — "Performance and efficiency comparison on 2D-3D-S (zero-shot)" (VGGT,
OmniStereo, LightStereo, FastViDAR: AbsRel, RMSE, Log10, δ<1.25, Time); ``ablation_hierarchy`` —
"Ablation A — Hierarchy" (No-Global vs AHA); ``fusion`` — "Fusion strategies" (No-fusion, Nearest,
Weighted, Mean). Each is written as LaTeX (booktabs, best in bold) and Markdown.

Rules: every paper row comes from ``leaderboard/paper_reference.csv`` and is labelled *reported*; every
measured row comes from ``leaderboard/leaderboard.csv`` (``source = measured``; the latest matching row
wins) and a table row with no measured result reads *missing* — a number is never copied across. The
Time column of measured rows comes from ``leaderboard/timings.csv`` (written by ``omnibench bench``; model-only
median ms), with the device and backend of each timing used named in the caption; the paper's times are
the paper's (RTX 4090) and labelled reported. Best values are bolded within the reported rows and within
the measured rows separately (the two are on different data and hardware).
"""

from __future__ import annotations

import csv
import math
import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable, Iterable, Mapping

from omnibench.errors import InputError

REFERENCE_PATH = Path("leaderboard") / "paper_reference.csv"
TIMINGS_PATH = Path("leaderboard") / "timings.csv"

METRICS = (("abs_rel", "AbsRel", True), ("rmse", "RMSE", True), ("log10", "Log10", True),
           ("delta1", "δ<1.25", False))


@dataclass(frozen=True)
class RowSpec:
    """One row of a paper table: its label, its key in ``paper_reference.csv`` (table, row) and a
    predicate choosing measured leaderboard rows."""

    label: str
    match: Callable[[Mapping[str, str]], bool]
    timing: Callable[[Mapping[str, str]], bool] | None = None


def _eq(**want) -> Callable[[Mapping[str, str]], bool]:
    def pred(r: Mapping[str, str]) -> bool:
        for k, v in want.items():
            got = (r.get(k) or "").strip()
            if isinstance(v, tuple):
                if got not in v:
                    return False
            elif got != v:
                return False
        return True

    return pred


# fused scoring, metric (no alignment) unless a row says otherwise — as in the paper
_FUSED = dict(mode="fused", alignment="none")


@dataclass(frozen=True)
class TableSpec:
    key: str
    caption: str
    rows: tuple[RowSpec, ...]
    time: bool
    #: include measured rows of methods not in the paper (e.g. sgbm) after the paper's rows
    extras: bool = False


def table_specs() -> tuple[TableSpec, ...]:
    fv_time = lambda variant: _eq(method="fastvidar", variant=variant)  # noqa: E731
    main = TableSpec(
        "main", "Performance and efficiency comparison on 2D-3D-S (zero-shot)",
        (RowSpec("VGGT", _eq(method="vggt", **_FUSED), _eq(method="vggt")),
         RowSpec("OmniStereo", _eq(method="omnistereo", **_FUSED), _eq(method="omnistereo")),
         RowSpec("LightStereo", _eq(method="lightstereo", **_FUSED), _eq(method="lightstereo")),
         RowSpec("FastViDAR", _eq(method="fastvidar", variant=("aha", ""), fusion="mean", **_FUSED), fv_time("aha"))),
        time=True, extras=True)
    hier = TableSpec(
        "ablation_hierarchy", "Ablation A - Hierarchy (w: window, f: frame-level, g: global-level)",
        (RowSpec("No-Global (w+f)", _eq(method="fastvidar", variant="no-global", fusion="mean", **_FUSED),
                 fv_time("no-global")),
         RowSpec("AHA (w+f+g)", _eq(method="fastvidar", variant="aha", fusion="mean", **_FUSED), fv_time("aha"))),
        time=True)
    fusion = TableSpec(
        "fusion", "Fusion strategies comparison",
        (RowSpec("No-fusion", _eq(method="fastvidar", variant=("aha", ""), fusion="none", mode="per-view",
                                  alignment="none")),
         RowSpec("Nearest", _eq(method="fastvidar", variant=("aha", ""), fusion="nearest", **_FUSED)),
         RowSpec("Weighted", _eq(method="fastvidar", variant=("aha", ""), fusion="weighted", **_FUSED)),
         RowSpec("Mean", _eq(method="fastvidar", variant=("aha", ""), fusion="mean", **_FUSED))),
        time=False)
    return (main, hier, fusion)


# --------------------------------------------------------------------------- inputs

def _read_csv(path: Path) -> list[dict[str, str]]:
    if not path.exists():
        return []
    with open(path, newline="") as f:
        return [{k: (v or "") for k, v in r.items() if k is not None} for r in csv.DictReader(f)]


def load_reference(path: str | os.PathLike = REFERENCE_PATH) -> list[dict[str, str]]:
    """The paper's rows; every one must be labelled ``reported``."""
    path = Path(path)
    if not path.exists():
        raise InputError(f"paper reference table {path} not found (it ships with omnibench in leaderboard/)")
    rows = _read_csv(path)
    for r in rows:
        if r.get("source") != "reported":
            raise InputError(f"{path}: row {r.get('table')}/{r.get('row')} is not labelled 'reported'")
    return rows


def _f(v: str) -> float:
    try:
        x = float(v)
    except (TypeError, ValueError):
        return math.nan
    return x


# --------------------------------------------------------------------------- the table model

@dataclass
class Cell:
    value: float = math.nan
    text: str = ""
    bold: bool = False


@dataclass
class Row:
    label: str
    source: str  # reported | measured | missing
    data: str
    cells: list[Cell]


@dataclass
class Table:
    key: str
    caption: str
    header: list[str]
    rows: list[Row]
    notes: list[str] = field(default_factory=list)


def _latest(rows: list[Mapping[str, str]]) -> Mapping[str, str] | None:
    return max(rows, key=lambda r: r.get("date", "")) if rows else None


def _timing_for(spec: RowSpec, timings: list[Mapping[str, str]]) -> Mapping[str, str] | None:
    if spec.timing is None:
        return None
    return _latest([t for t in timings if spec.timing(t) and t.get("source") in ("measured", "trtexec")
                    and math.isfinite(_f(t.get("median_ms", "")))])


def _timing_note(t: Mapping[str, str]) -> str:
    res = f"{t.get('frames', '?')}x{t.get('height', '?')}x{t.get('width', '?')}"
    return (f"{t.get('method')}{'/' + t['variant'] if t.get('variant') else ''}: {t.get('device', '?')}, "
            f"{t.get('backend', '?')} {t.get('precision', '')}, {res}, weights {t.get('weights') or '?'}, "
            f"median of {t.get('iters', '?')} runs "
            f"({t.get('source')}, {t.get('date', '')[:10]})")


def build_tables(leaderboard: Iterable[Mapping[str, str]], reference: Iterable[Mapping[str, str]],
                 timings: Iterable[Mapping[str, str]] = (), *, dataset: str | None = None,
                 split: str | None = None, timing_device: str | None = None,
                 timing_backend: str | None = None) -> dict[str, Table]:
    """The three tables from leaderboard rows (optionally only ``dataset``/``split``), the paper's
    reference rows and timing rows (optionally only those whose device contains ``timing_device`` /
    whose backend is ``timing_backend``; otherwise the latest timing of each method is used)."""
    lb = [r for r in leaderboard if (r.get("source") or "measured") == "measured"
          and (dataset is None or r.get("dataset") == dataset) and (split is None or r.get("split") == split)]
    ref = list(reference)
    tim = [t for t in timings if (timing_device is None or timing_device.lower() in (t.get("device") or "").lower())
           and (timing_backend is None or t.get("backend") == timing_backend)]
    out: dict[str, Table] = {}
    for spec in table_specs():
        header = ["Method", "Source", "Data", *[m[1] for m in METRICS]] + (["Time (ms)"] if spec.time else [])
        header.append("Coverage")
        rows: list[Row] = []
        notes: list[str] = []
        matched_ids: set[int] = set()
        for rs in spec.rows:
            paper = [r for r in ref if r.get("table") == spec.key and r.get("row") == rs.label]
            if paper:
                p = paper[0]
                cells = [Cell(_f(p.get(k, ""))) for k, _, _ in METRICS]
                if spec.time:
                    tv = _f(p.get("time_ms", ""))
                    cells.append(Cell(tv, "" if math.isfinite(tv) else "—"))
                cells.append(Cell(math.nan, "—"))
                rows.append(Row(rs.label, "reported", p.get("dataset", ""), cells))
            cand = [r for r in lb if rs.match(r)]
            m = _latest(cand)
            if m is None:
                cells = [Cell(math.nan, "missing") for _ in METRICS]
                if spec.time:
                    t = _timing_for(rs, tim)
                    cells.append(Cell(_f(t["median_ms"])) if t else Cell(math.nan, "missing"))
                    if t:
                        notes.append(_timing_note(t))
                cells.append(Cell(math.nan, "missing"))
                rows.append(Row(rs.label, "missing", "", cells))
                continue
            matched_ids.add(id(m))
            cells = [Cell(_f(m.get(k, ""))) for k, _, _ in METRICS]
            if spec.time:
                t = _timing_for(rs, tim)
                cells.append(Cell(_f(t["median_ms"])) if t else Cell(math.nan, "missing"))
                if t:
                    notes.append(_timing_note(t))
            cells.append(Cell(_f(m.get("coverage", ""))))
            rows.append(Row(rs.label, "measured", _data_label(m), cells))
        if spec.extras:
            known = {"vggt", "omnistereo", "lightstereo", "fastvidar"}
            extra: dict[str, list] = {}
            for r in lb:
                if r.get("method") not in known and r.get("mode") == "fused":
                    extra.setdefault(f"{r.get('method')}|{r.get('alignment')}", []).append(r)
            for r in lb:  # labelled extra rows of paper methods, e.g. VGGT median-aligned
                if r.get("method") in known and r.get("mode") == "fused" and r.get("alignment") not in ("none", ""):
                    extra.setdefault(f"{r.get('method')}|{r.get('alignment')}", []).append(r)
            for key in sorted(extra):
                m = _latest(extra[key])
                method, align = key.split("|")
                label = _pretty(method) + (f" ({align}-aligned)" if align not in ("none", "") else "")
                cells = [Cell(_f(m.get(k, ""))) for k, _, _ in METRICS]
                if spec.time:
                    t = _latest([t for t in tim if t.get("method") == method and math.isfinite(_f(t.get("median_ms", "")))])
                    cells.append(Cell(_f(t["median_ms"])) if t else Cell(math.nan, "missing"))
                    if t:
                        notes.append(_timing_note(t))
                cells.append(Cell(_f(m.get("coverage", ""))))
                rows.append(Row(label, "measured", _data_label(m), cells))
        _bold_best(rows, spec.time)
        out[spec.key] = Table(spec.key, spec.caption, header, rows, sorted(set(notes)))
    return out


_PRETTY = {"vggt": "VGGT", "omnistereo": "OmniStereo", "lightstereo": "LightStereo", "fastvidar": "FastViDAR",
           "sgbm": "SGBM", "predictions": "Predictions"}


def _pretty(method: str) -> str:
    return _PRETTY.get(method, method)


def _data_label(r: Mapping[str, str]) -> str:
    return f"{r.get('dataset') or '?'}:{r.get('split') or 'all'} ({r.get('n_groups') or '?'} groups)"


def _bold_best(rows: list[Row], has_time: bool) -> None:
    lower = [lo for _, _, lo in METRICS] + ([True] if has_time else [])
    for source in ("reported", "measured"):
        group = [r for r in rows if r.source == source]
        for j, lo in enumerate(lower):
            vals = [r.cells[j].value for r in group if math.isfinite(r.cells[j].value)]
            if len(vals) < 2:
                continue
            best = min(vals) if lo else max(vals)
            for r in group:
                v = r.cells[j].value
                # the paper prints 3 decimals: ties at that precision are all best
                if math.isfinite(v) and round(v, 3) == round(best, 3):
                    r.cells[j].bold = True


# --------------------------------------------------------------------------- rendering

def _num(c: Cell, col: str) -> str:
    if c.text:
        return c.text
    if not math.isfinite(c.value):
        return "—"
    if col == "Time (ms)":
        return f"{c.value:.0f}" if float(c.value).is_integer() else f"{c.value:.1f}"
    return f"{c.value:.3f}"


_LATEX_HEAD = {"AbsRel": r"AbsRel$\downarrow$", "RMSE": r"RMSE$\downarrow$", "Log10": r"Log10$\downarrow$",
               "δ<1.25": r"$\delta < 1.25$ $\uparrow$", "Time (ms)": r"Time (ms)$\downarrow$",
               "Coverage": r"Coverage$\uparrow$"}
_MD_HEAD = {"AbsRel": "AbsRel↓", "RMSE": "RMSE↓", "Log10": "Log10↓", "δ<1.25": "δ<1.25↑",
            "Time (ms)": "Time (ms)↓", "Coverage": "Coverage↑"}


_TEX_MAP = {"\\": r"\textbackslash{}", "&": r"\&", "%": r"\%", "_": r"\_", "#": r"\#", "$": r"\$",
            "{": r"\{", "}": r"\}", "—": "---", "δ": r"$\delta$", "~": r"\textasciitilde{}", "^": r"\^{}"}


def _tex_escape(s: str) -> str:
    """Escape LaTeX specials in one pass (so replacements are never escaped again)."""
    return "".join(_TEX_MAP.get(ch, ch) for ch in s)


def render_latex(t: Table) -> str:
    """A booktabs ``table`` environment; best values in ``\\textbf``; reported and measured rows
    interleaved per method with a caption naming where the numbers and timings come from."""
    ncol = len(t.header)
    lines = [r"% generated by omnibench tables; paper rows are reported, the others measured by omnibench",
             r"\begin{table}[t]", r"\centering",
             r"\caption{" + _tex_escape(t.caption) + ". " + _tex_escape(_caption_tail(t)) + "}",
             r"\label{tab:omnibench-" + t.key.replace("_", "-") + "}",
             r"\setlength\tabcolsep{4pt}", r"\begin{tabular}{lll" + "c" * (ncol - 3) + "}", r"\toprule",
             " & ".join(_LATEX_HEAD.get(h, h) for h in t.header) + r" \\", r"\midrule"]
    prev = None
    for r in t.rows:
        if prev is not None and prev != r.label and r.source == "reported":
            lines.append(r"\addlinespace")
        prev = r.label
        cells = [_tex_escape(r.label), r.source, _tex_escape(r.data)]
        for c, h in zip(r.cells, t.header[3:]):
            s = _tex_escape(_num(c, h))
            cells.append(r"\textbf{" + s + "}" if c.bold else s)
        lines.append(" & ".join(cells) + r" \\")
    lines += [r"\bottomrule", r"\end{tabular}", r"\end{table}", ""]
    return "\n".join(lines)


def render_markdown(t: Table) -> str:
    lines = [f"**{t.caption}.** {_caption_tail(t)}", "",
             "| " + " | ".join(_MD_HEAD.get(h, h) for h in t.header) + " |",
             "|" + "|".join(["---"] * 3 + ["---:"] * (len(t.header) - 3)) + "|"]
    for r in t.rows:
        cells = [r.label, r.source, r.data]
        for c, h in zip(r.cells, t.header[3:]):
            s = _num(c, h)
            cells.append(f"**{s}**" if c.bold else s)
        lines.append("| " + " | ".join(cells) + " |")
    lines.append("")
    return "\n".join(lines)


def _caption_tail(t: Table) -> str:
    s = ("Rows marked reported are the paper's numbers (times on an RTX 4090); measured rows are "
         "omnibench's, on the data named; missing = not measured. Best per column in bold, within "
         "reported and within measured rows.")
    if "Time (ms)" in t.header:
        s += " Measured times (model only, batch 1): " + ("; ".join(t.notes) if t.notes else "none recorded") + "."
    return s


def write_tables(out_dir: str | os.PathLike, leaderboard: Iterable[Mapping[str, str]],
                 reference: Iterable[Mapping[str, str]], timings: Iterable[Mapping[str, str]] = (),
                 **filters: Any) -> list[Path]:
    """Write ``<key>.tex`` and ``<key>.md`` for the three tables into ``out_dir``; returns the paths."""
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    paths = []
    for key, t in build_tables(leaderboard, reference, timings, **filters).items():
        for ext, text in (("tex", render_latex(t)), ("md", render_markdown(t))):
            p = out_dir / f"{key}.{ext}"
            tmp = p.with_name(p.name + ".tmp")
            tmp.write_text(text, encoding="utf-8")
            os.replace(tmp, p)
            paths.append(p)
    return paths


def load_timings(path: str | os.PathLike = TIMINGS_PATH) -> list[dict[str, str]]:
    """Rows of ``leaderboard/timings.csv`` ([] when absent)."""
    return _read_csv(Path(path))
