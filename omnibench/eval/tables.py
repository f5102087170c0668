"""The paper's three tables regenerated from the leaderboards, paper rows beside measured rows.

Tables (paper §IV, numbered in their order in the paper): ``main`` — Table III, "Performance and
efficiency comparison on 2D-3D-S (zero-shot)" (VGGT, OmniStereo, LightStereo, FastViDAR: AbsRel,
RMSE, Log10, δ<1.25, Time); ``ablation_hierarchy`` — Table I, "Ablation A — Hierarchy" (No-Global vs
AHA); ``fusion`` — Table II, "Fusion strategies" (No-fusion, Nearest, Weighted, Mean). Each is written
as LaTeX (booktabs, best in bold) and Markdown.

Rules (a table never mixes protocols):

* every paper row comes from ``leaderboard/paper_reference.csv`` and is labelled *reported*;
* a measured row (``leaderboard.csv``, ``source = measured``; the latest matching row wins) enters a
  paper table only when it was measured on that table's data (``paper_data``: ``hm3d-test`` for
  Tables I-II, ``s2d3ds-zeroshot`` for Table III; :func:`omnibench.eval.paper_data.paper_data_of`) under
  the paper's protocol, every setting read from the row's own columns (:data:`PAPER_PROTOCOL`: ε = 1e-6,
  no range cap, minimum range or clamp, a paper mask, scene averaging, no area weighting, the complete
  split — no ``--limit``); a setting the row does not record fails. Every other measured row goes into
  a table of its own per dataset, split, mask and protocol (key ``<table>.<dataset>``), with the same
  columns, no reported rows and only the methods measured on that data, titled by that data ("SGBM
  on demo:test, columns as the paper's Table III (not the paper's data; ...)");
* one table holds one mask and one fusion splatting rule: rows scored with ``--mask common`` form
  ``<key>.common-mask``, rows scored with ``--splat paper`` ``<key>.paper-splat``; every row states its
  mask and alignment;
* in a paper table, a row with no measured result reads *missing* in every cell, Time included;
* the Time of a measured row comes only from a timing (``leaderboard/timings.csv``, model-only
  median ms) of the same method, variant, preset and input size (S x H x W: the data's for methods that
  run on the ERP views as given, the method's own protocol size for VGGT and LightStereo, which
  resample them); otherwise it reads *not timed*. The device and backend of each timing used are named in the caption; the paper's
  times are the paper's (RTX 4090) and labelled reported. Best values are bolded within the
  reported rows and within the measured rows separately.
"""

from __future__ import annotations

import csv
import math
import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable, Iterable, Mapping

from omnibench.errors import InputError
from omnibench.resources import asset_path

#: The paper's reported numbers, shipped with the package (the source tree's
#: leaderboard/paper_reference.csv is the user-facing copy).
REFERENCE_PATH = asset_path("leaderboard", "paper_reference.csv")

#: The column after the paper's metrics: each method's own share of GT-valid pixels.
COVERAGE_KEY = "coverage"
TIME_HEADER = "Time (ms)"


def _metrics():
    """The paper tables' metric columns (registry entries with ``paper_table``), in order."""
    from omnibench.eval.metrics import paper_metrics

    return paper_metrics()


def _coverage_label() -> str:
    from omnibench.eval.metrics import metric_specs

    return metric_specs()[COVERAGE_KEY].label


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
    #: the data of the paper's table (a ``paper_data`` value, :func:`omnibench.eval.paper_data.paper_data_of`)
    paper_data: str = "hm3d-test"
    #: include measured rows of methods not in the paper (e.g. sgbm) after the paper's rows
    extras: bool = False
    #: the table's number in the paper (its tables in order of appearance)
    number: str = ""


#: the paper's ε (§IV-B "Unless stated, ε = 10^-6")
PAPER_EPS = 1e-6


def _is(*values: str) -> Callable[[str], bool]:
    return lambda v: v in values


def _eps_ok(v: str) -> bool:
    return math.isclose(_f(v), PAPER_EPS, rel_tol=1e-9)


#: every protocol setting a paper table needs, each read from its leaderboard column: (column, the
#: paper's value in words, test of the recorded value). An empty cell (a leaderboard written before the
#: column existed) is "not recorded" and fails: a row enters a paper table only when each is known.
PAPER_PROTOCOL: tuple[tuple[str, str, Callable[[str], bool]], ...] = (
    ("eps", "1e-06", _eps_ok),
    ("range_cap", "none", _is("none")),
    ("min_depth", "none", _is("none")),
    ("clamp", "none", _is("none")),
    # the paper states both readings (docs/design.md §10); a paper table holds one of them
    ("mask", "per-method or common", _is("per-method", "common")),
    ("averaging", "scene", _is("scene")),
    ("area_weighting", "none", _is("none")),
    ("limit", "none (the complete split)", _is("none")),
)


def paper_protocol_differences(r: Mapping[str, str]) -> list[str]:
    """The protocol settings in which leaderboard row ``r`` differs from the paper's, one phrase each
    (``"eps 0.5 (the paper's: 1e-06)"``, ``"limit not recorded"``); [] = the paper's protocol."""
    out = []
    for col, paper, ok in PAPER_PROTOCOL:
        got = (r.get(col) or "").strip()
        if not got:
            out.append(f"{col.replace('_', ' ')} not recorded")
        elif not ok(got):
            out.append(f"{col.replace('_', ' ')} {got} (the paper's: {paper})")
    overlap = _training_overlap(r)
    if overlap:
        out.append(overlap)
    return out


def _training_overlap(r: Mapping[str, str]) -> str:
    """A phrase when the row's model was trained on some of its test scenes (``train_test_overlap``
    of ``N (id, ...)``, N > 0), else "" (none, or a method whose training data is not recorded)."""
    got = (r.get("train_test_overlap") or "").strip()
    if not got or got.split()[0] == "0":
        return ""
    return f"trained on {got} of its test scenes (training sets {r.get('train_sets') or 'not recorded'})"


def _paper_protocol(r: Mapping[str, str]) -> bool:
    return not paper_protocol_differences(r)


def _protocol_text(r: Mapping[str, str]) -> str:
    """The protocol of a row in a table of its own: averaging and ε, then every setting off the paper's."""
    parts = [f"averaging {r.get('averaging') or 'not recorded'}", f"eps {r.get('eps') or 'not recorded'}"]
    for col, _, ok in PAPER_PROTOCOL:
        got = (r.get(col) or "").strip()
        if col in ("averaging", "eps", "mask"):
            continue
        if not got:
            parts.append(f"{col.replace('_', ' ')} not recorded")
        elif not ok(got):
            parts.append(f"first {got} groups only (--limit)" if col == "limit" else f"{col.replace('_', ' ')} {got}")
    overlap = _training_overlap(r)
    if overlap:
        parts.append(overlap)
    return ", ".join(parts)


def table_specs() -> tuple[TableSpec, ...]:
    fv_time = lambda variant: _eq(method="fastvidar", variant=variant)  # noqa: E731
    main = TableSpec(
        "main", "Performance and efficiency comparison on 2D-3D-S (zero-shot)",
        (RowSpec("VGGT", _eq(method="vggt", **_FUSED), _eq(method="vggt")),
         RowSpec("OmniStereo", _eq(method="omnistereo", **_FUSED), _eq(method="omnistereo")),
         RowSpec("LightStereo", _eq(method="lightstereo", **_FUSED), _eq(method="lightstereo")),
         RowSpec("FastViDAR", _eq(method="fastvidar", variant=("aha", ""), fusion="mean", **_FUSED), fv_time("aha"))),
        time=True, paper_data="s2d3ds-zeroshot", extras=True, number="III")
    hier = TableSpec(
        "ablation_hierarchy", "Ablation A - Hierarchy (w: window, f: frame-level, g: global-level)",
        (RowSpec("No-Global (w+f)", _eq(method="fastvidar", variant="no-global", fusion="mean", **_FUSED),
                 fv_time("no-global")),
         RowSpec("AHA (w+f+g)", _eq(method="fastvidar", variant="aha", fusion="mean", **_FUSED), fv_time("aha"))),
        time=True, number="I")
    fusion = TableSpec(
        "fusion", "Fusion strategies comparison",
        (RowSpec("No-fusion", _eq(method="fastvidar", variant=("aha", ""), fusion="none", mode="per-view",
                                  alignment="none")),
         RowSpec("Nearest", _eq(method="fastvidar", variant=("aha", ""), fusion="nearest", **_FUSED)),
         RowSpec("Weighted", _eq(method="fastvidar", variant=("aha", ""), fusion="weighted", **_FUSED)),
         RowSpec("Mean", _eq(method="fastvidar", variant=("aha", ""), fusion="mean", **_FUSED))),
        time=False, number="II")
    return (main, hier, fusion)


# --------------------------------------------------------------------------- inputs

def _read_csv(path: Path) -> list[dict[str, str]]:
    from omnibench.fs.csvfile import csv_errors, open_csv

    if not path.exists():
        return []
    with open_csv(path) as f, csv_errors(path, reader := csv.DictReader(f)):
        return [{k: (v or "") for k, v in r.items() if k is not None} for r in reader]


def load_reference(path: str | os.PathLike = REFERENCE_PATH) -> list[dict[str, str]]:
    """The paper's rows; every one must be labelled ``reported``."""
    path = Path(path)
    if not path.exists():
        raise InputError(f"paper reference table {path} not found")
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
    mask: str = ""
    align: str = ""
    method: str = ""


@dataclass
class Table:
    key: str
    caption: str
    header: list[str]
    rows: list[Row]
    notes: list[str] = field(default_factory=list)


def _latest(rows: list[Mapping[str, str]]) -> Mapping[str, str] | None:
    return max(rows, key=lambda r: r.get("date", "")) if rows else None


def _timed_size(m: Mapping[str, str]) -> str:
    """The S x H x W a timing of measured row ``m`` must have: the data's (``input_size``) for a method
    that runs on the ERP views as given (its protocol size is an ERP, W = 2H), else the method's own
    protocol size (VGGT, LightStereo resample the views to 518 / 512 squares) at the data's S."""
    from omnibench.bench.runner import protocol_size

    size = (m.get("input_size") or "").strip()
    parts = size.split("x")
    if len(parts) != 3 or not all(p.isdigit() for p in parts):
        return ""
    frames, h, w = protocol_size(str(m.get("method") or ""), int(parts[0]))
    return size if w == 2 * h else f"{frames}x{h}x{w}"


def _timing_for(spec_timing: Callable[[Mapping[str, str]], bool] | None, m: Mapping[str, str],
                timings: list[Mapping[str, str]]) -> Mapping[str, str] | None:
    """The latest timing of measured row ``m``'s method, variant, preset and input size (S x H x W)."""
    if spec_timing is None:
        return None
    size = _timed_size(m)

    def same(t: Mapping[str, str]) -> bool:
        return (t.get("method") == m.get("method") and (t.get("variant") or "") == (m.get("variant") or "")
                and (t.get("preset") or "") == (m.get("preset") or "") and bool(size)
                and f"{t.get('frames')}x{t.get('height')}x{t.get('width')}" == size)

    return _latest([t for t in timings if spec_timing(t) and same(t) and t.get("source") in ("measured", "trtexec")
                    and math.isfinite(_f(t.get("median_ms", "")))])


def _timing_note(t: Mapping[str, str]) -> str:
    res = f"{t.get('frames', '?')}x{t.get('height', '?')}x{t.get('width', '?')}"
    return (f"{t.get('method')}{'/' + t['variant'] if t.get('variant') else ''}: {t.get('device', '?')}, "
            f"{t.get('backend', '?')} {t.get('precision', '')}, {res}, weights {t.get('weights') or '?'}, "
            f"median of {t.get('iters', '?')} runs "
            f"({t.get('source')}, {t.get('date', '')[:10]})")


def _time_cell(spec_timing, m, tim, notes: list[str]) -> Cell:
    t = _timing_for(spec_timing, m, tim)
    if t is None:
        return Cell(math.nan, "not timed")
    notes.append(_timing_note(t))
    return Cell(_f(t["median_ms"]))


def _measured_row(label: str, m: Mapping[str, str], spec_timing, spec: TableSpec, tim, notes: list[str]) -> Row:
    cells = [Cell(_f(m.get(e.name, ""))) for e in _metrics()]
    if spec.time:
        cells.append(_time_cell(spec_timing, m, tim, notes))
    cells.append(Cell(_f(m.get(COVERAGE_KEY, ""))))
    return Row(label, "measured", _data_label(m), cells, m.get("mask") or "per-method", m.get("alignment") or "none",
               str(m.get("method") or ""))


def _table(spec: TableSpec, key: str, caption: str, lb: list[Mapping[str, str]], ref: list[Mapping[str, str]],
           tim: list[Mapping[str, str]], mask: str, measured_only: bool = False) -> Table:
    """One table: ``spec``'s rows from the measured rows ``lb`` (one data set, one mask) and, for a
    paper table, the reported rows ``ref``. ``measured_only`` (a table of other data): a row nothing
    was measured for is left out instead of reading *missing*."""
    header = ["Method", "Source", "Data", "Mask", "Align", *[e.label for e in _metrics()]] + \
        ([TIME_HEADER] if spec.time else []) + [_coverage_label()]
    n_cells = len(header) - 5
    rows: list[Row] = []
    notes: list[str] = []
    for rs in spec.rows:
        paper = [r for r in ref if r.get("table") == spec.key and r.get("row") == rs.label]
        if paper:
            p = paper[0]
            cells = [Cell(_f(p.get(e.name, ""))) for e in _metrics()]
            if spec.time:
                tv = _f(p.get("time_ms", ""))
                cells.append(Cell(tv, "" if math.isfinite(tv) else "—"))
            cells.append(Cell(math.nan, "—"))
            rows.append(Row(rs.label, "reported", p.get("dataset", ""), cells, "paper", "—"))
        m = _latest([r for r in lb if rs.match(r)])
        if m is None and measured_only:
            continue
        if m is None:
            rows.append(Row(rs.label, "missing", "", [Cell(math.nan, "missing") for _ in range(n_cells)], mask, ""))
        else:
            rows.append(_measured_row(rs.label, m, rs.timing, spec, tim, notes))
    if spec.extras:
        known = {"vggt", "omnistereo", "lightstereo", "fastvidar"}
        extra: dict[str, list] = {}
        for r in lb:
            aligned = (r.get("alignment") or "none") != "none"
            if r.get("mode") == "fused" and (r.get("method") not in known or aligned):
                extra.setdefault(f"{r.get('method')}|{r.get('alignment')}", []).append(r)
        for k in sorted(extra):
            m = _latest(extra[k])
            method, align = k.split("|")
            label = _pretty(method) + (f" ({align}-aligned)" if align not in ("none", "") else "")
            rows.append(_measured_row(label, m, _eq(method=method), spec, tim, notes))
    _bold_best(rows, spec.time)
    return Table(key, caption, header, rows, sorted(set(notes)))


def _kind(r: Mapping[str, str]) -> tuple[str, str]:
    """(mask, splatting rule) of a measured row: one table holds one of each. The paper rule at
    thresholds other than its default is a rule of its own, ``paper@R7,R5,R3``."""
    from omnibench.geometry.splat import PAPER_RANGES_M

    splat = r.get("splat") or "footprint"
    ranges = (r.get("splat_ranges") or "").strip()
    if splat == "paper" and ranges and ranges != ",".join(repr(float(x)) for x in PAPER_RANGES_M):
        splat = f"paper@{ranges}"
    return (r.get("mask") or "per-method", splat)


def _kind_suffix(mask: str, splat: str) -> str:
    return ("" if mask == "per-method" else f".{_slug(mask)}-mask") + ("" if splat == "footprint" else
                                                                      f".{_slug(splat)}-splat")


def _splat_text(splat: str) -> str:
    rule, _, ranges = splat.partition("@")
    return f"{rule} (thresholds {ranges} m)" if ranges else rule


def _slug(text: str) -> str:
    return "".join(ch if ch.isalnum() or ch in "-_" else "-" for ch in text).strip("-") or "data"


def build_tables(leaderboard: Iterable[Mapping[str, str]], reference: Iterable[Mapping[str, str]],
                 timings: Iterable[Mapping[str, str]] = (), *, dataset: str | None = None,
                 split: str | None = None, timing_device: str | None = None,
                 timing_backend: str | None = None) -> dict[str, Table]:
    """The paper's three tables and the tables of other measured data (see the module docstring) from
    leaderboard rows (optionally only ``dataset``/``split``), the paper's reference rows and timing rows
    (optionally only those whose device contains ``timing_device`` / whose backend is ``timing_backend``).
    Keys: ``main``, ``ablation_hierarchy``, ``fusion`` (always), ``<key>.common-mask`` and
    ``<key>.<dataset>[...]`` when such rows exist."""
    lb = [r for r in leaderboard if (r.get("source") or "measured") == "measured"
          and (dataset is None or r.get("dataset") == dataset) and (split is None or r.get("split") == split)]
    ref = list(reference)
    tim = [t for t in timings if (timing_device is None or timing_device.lower() in (t.get("device") or "").lower())
           and (timing_backend is None or t.get("backend") == timing_backend)]
    out: dict[str, Table] = {}
    for spec in table_specs():
        on_paper = [r for r in lb if r.get("paper_data") == spec.paper_data and _paper_protocol(r)]
        kinds = [("per-method", "footprint")] + sorted({_kind(r) for r in on_paper} - {("per-method", "footprint")})
        for mask, splat in kinds:
            key = spec.key + _kind_suffix(mask, splat)
            rows_k = [r for r in on_paper if _kind(r) == (mask, splat)]
            out[key] = _table(spec, key, f"Table {spec.number} of the paper: {spec.caption} (mask: {mask}; "
                              f"fusion splatting: {_splat_text(splat)})", rows_k, ref, tim, mask)
        paper_ids = {id(r) for r in on_paper}
        groups: dict[tuple, list] = {}
        for r in lb:
            if id(r) not in paper_ids:
                gk = (r.get("dataset") or "?", r.get("split") or "all", *_kind(r), _protocol_text(r),
                      r.get("paper_data") or "")
                groups.setdefault(gk, []).append(r)
        used: set[str] = set()
        for (ds, sp, mask, splat, proto, pdata), rows_g in sorted(groups.items()):
            t = _table(spec, "", "", rows_g, [], tim, mask, measured_only=True)
            if not t.rows:
                continue
            key = f"{spec.key}.{_slug(ds)}" + ("" if sp in ("test", "all") else f"-{_slug(sp)}")
            key += _kind_suffix(mask, splat)
            base, n = key, 2
            while key in used:  # the same data under another protocol
                key, n = f"{base}.protocol{n}", n + 1
            used.add(key)
            if pdata and pdata != spec.paper_data:
                where = f"the paper's {pdata} data, not this table's {spec.paper_data}"
            elif pdata:
                diffs = sorted({d for r in rows_g for d in paper_protocol_differences(r)})
                where = f"the paper's {pdata} data under another protocol: {', '.join(diffs)}"
            else:
                where = "not the paper's data"
            methods = ", ".join(dict.fromkeys(_pretty(r.method) for r in t.rows))
            t.key = key
            t.caption = (f"{methods} on {ds}:{sp}, columns as the paper's Table {spec.number} ({where}; mask: "
                         f"{mask}; fusion splatting: {_splat_text(splat)}; {proto}) - not comparable with the "
                         f"paper's numbers")
            out[key] = t
    return out


def _pretty(method: str) -> str:
    """A method's display name: the ``label`` of its registry entry, else the name as written."""
    from omnibench.methods.registry import available_methods

    entry = available_methods().get(method)
    return (entry.label or method) if entry is not None else method


def _data_label(r: Mapping[str, str]) -> str:
    return f"{r.get('dataset') or '?'}:{r.get('split') or 'all'} ({r.get('n_groups') or '?'} groups)"


def _bold_best(rows: list[Row], has_time: bool) -> None:
    lower = [e.lower_is_better for e in _metrics()] + ([True] if has_time else [])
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
    if col == TIME_HEADER:
        return f"{c.value:.0f}" if float(c.value).is_integer() else f"{c.value:.1f}"
    from omnibench.eval.metrics import metric_specs

    fmt = next((e.fmt for e in metric_specs().values() if e.label == col), ".3f")
    return format(c.value, fmt)


def _heads(style: str) -> dict[str, str]:
    """Column header -> its ``latex`` or ``markdown`` rendering (metric metadata, plus the time column)."""
    from omnibench.eval.metrics import metric_specs

    heads = {e.label: getattr(e, style) for e in metric_specs().values()}
    heads[TIME_HEADER] = r"Time (ms)$\downarrow$" if style == "latex" else "Time (ms)↓"
    return heads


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
             r"\setlength\tabcolsep{4pt}", r"\begin{tabular}{lllll" + "c" * (ncol - 5) + "}", r"\toprule",
             " & ".join(_heads("latex").get(h, h) for h in t.header) + r" \\", r"\midrule"]
    prev = None
    for r in t.rows:
        if prev is not None and prev != r.label and r.source == "reported":
            lines.append(r"\addlinespace")
        prev = r.label
        cells = [_tex_escape(r.label), r.source, _tex_escape(r.data), _tex_escape(r.mask), _tex_escape(r.align)]
        for c, h in zip(r.cells, t.header[5:]):
            s = _tex_escape(_num(c, h))
            cells.append(r"\textbf{" + s + "}" if c.bold else s)
        lines.append(" & ".join(cells) + r" \\")
    lines += [r"\bottomrule", r"\end{tabular}", r"\end{table}", ""]
    return "\n".join(lines)


def render_markdown(t: Table) -> str:
    lines = [f"**{t.caption}.** {_caption_tail(t)}", "",
             "| " + " | ".join(_heads("markdown").get(h, h) for h in t.header) + " |",
             "|" + "|".join(["---"] * 5 + ["---:"] * (len(t.header) - 5)) + "|"]
    for r in t.rows:
        cells = [r.label, r.source, r.data, r.mask, r.align]
        for c, h in zip(r.cells, t.header[5:]):
            s = _num(c, h)
            cells.append(f"**{s}**" if c.bold else s)
        lines.append("| " + " | ".join(cells) + " |")
    lines.append("")
    return "\n".join(lines)


def _caption_tail(t: Table) -> str:
    paper = any(r.source == "reported" for r in t.rows)
    s = ("Rows marked reported are the paper's numbers (times on an RTX 4090); " if paper else "") + (
        "measured rows are omnibench's, on the data named, with the mask (per-method: GT-valid and "
        "method-available; common: one mask for every method of a group) and alignment stated per row"
        + ("; missing = not measured" if any(r.source == "missing" for r in t.rows) else "") + ". Best per column in bold"
        + (", within the paper's and within the measured rows." if paper else "."))
    if TIME_HEADER in t.header:
        s += (" Measured times (model only, batch 1; only a timing of the row's method, variant, preset and "
              "input size counts, else not timed): " + ("; ".join(t.notes) if t.notes else "none recorded") + ".")
    return s


def write_tables(out_dir: str | os.PathLike, leaderboard: Iterable[Mapping[str, str]],
                 reference: Iterable[Mapping[str, str]], timings: Iterable[Mapping[str, str]] = (),
                 **filters: Any) -> list[Path]:
    """Write ``<key>.tex`` and ``<key>.md`` for the three tables into ``out_dir``; returns the paths."""
    from omnibench.fs.atomic import atomic_write_text
    from omnibench.fs.guard import output_folder

    out_dir = output_folder(out_dir)
    paths = []
    for key, t in build_tables(leaderboard, reference, timings, **filters).items():
        for ext, text in (("tex", render_latex(t)), ("md", render_markdown(t))):
            p = out_dir / f"{key}.{ext}"
            atomic_write_text(p, text)
            paths.append(p)
    return paths


def load_timings(path: str | os.PathLike) -> list[dict[str, str]]:
    """Rows of ``leaderboard/timings.csv`` ([] when absent)."""
    return _read_csv(Path(path))
