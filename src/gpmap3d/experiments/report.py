"""The one report helper of every experiment: Markdown built block by block, written with its JSON.

Each experiment (bunny, la3dm, GPIS study, clustering) renders its report from the
results dict alone, so that a report can be rebuilt from the JSON file beside it.
:class:`Report` collects blocks (a title, the machine line, paragraphs, a parameter
table, result tables, figures) and :meth:`Report.write` writes the results JSON and
the Markdown, each atomically (a temporary file renamed over the target), the
Markdown rendered before either file is touched.

Examples
--------
>>> r = Report("Demo").machine({"nproc": 2, "cpu": "CPU", "python": "3.11", "torch": "2.3",
...     "torch_threads": 2, "cuda": None}, seconds=12.3)
>>> print(r.table(["map", "AUC"], [["GP", fmt(0.97512)], ["OctoMap", fmt(None)]]).markdown())
# Demo
<BLANKLINE>
Machine: 2 cores, CPU, Python 3.11, torch 2.3 (2 threads). Whole run: 12 s.
<BLANKLINE>
| map | AUC |
|---|---|
| GP | 0.975 |
| OctoMap | – |
<BLANKLINE>
"""

from __future__ import annotations

import math
import os
from collections.abc import Iterable, Mapping, Sequence
from pathlib import Path

from ..io import atomic_write, write_json

__all__ = ["Report", "fmt", "machine_sentence"]


def fmt(x: float | None, spec: str = ".3f", missing: str = "–") -> str:
    """``x`` formatted with the format ``spec``, or ``missing`` if ``x`` is None or not finite.

    >>> fmt(0.12345), fmt(1.5, ".1f"), fmt(float("nan"))
    ('0.123', '1.5', '–')
    """
    if x is None or not math.isfinite(x):
        return missing
    return format(x, spec)


def machine_sentence(
    machine: Mapping | None = None, seconds: float | None = None, *, what: str = "Whole run"
) -> str:
    """One sentence describing the machine (and the run time, if given), for a report.

    Parameters
    ----------
    machine : mapping, optional
        As returned by :func:`gpmap3d._machine.describe` (stored in the results);
        described afresh when None.
    seconds : float, optional
        Wall time of the run, seconds.
    what : str
        What ``seconds`` measured ("Whole run", "Whole study", ...).
    """
    if machine is None:
        from .._machine import describe

        machine = describe()
    m = machine
    text = (
        f"Machine: {m['nproc']} cores, {m['cpu']}, Python {m['python']}, torch {m['torch']} "
        f"({m['torch_threads']} threads)"
    )
    if m.get("cuda"):
        text += f", GPU {m['cuda']}"
    text += "."
    if seconds is not None:
        text += f" {what}: {seconds:.0f} s."
    return text


def _row(cells: Iterable[object]) -> str:
    return "|" + "|".join(f" {c} " if str(c) else " " for c in cells) + "|"


class Report:
    """A Markdown report under construction; each method appends one block and returns ``self``.

    Parameters
    ----------
    title : str
        The level-1 heading.
    """

    def __init__(self, title: str) -> None:
        self._blocks: list[str] = [f"# {title}"]

    def section(self, title: str) -> Report:
        """A level-2 heading."""
        self._blocks.append(f"## {title}")
        return self

    def paragraph(self, *lines: str) -> Report:
        """One paragraph of ``lines`` (joined by newlines, which Markdown renders as spaces)."""
        self._blocks.append("\n".join(lines))
        return self

    def machine(
        self, machine: Mapping | None = None, seconds: float | None = None, *, what="Whole run"
    ) -> Report:
        """The machine line (:func:`machine_sentence`) as a paragraph."""
        return self.paragraph(machine_sentence(machine, seconds, what=what))

    def table(self, header: Sequence[object], rows: Iterable[Sequence[object]]) -> Report:
        """A table: one header cell per column, then rows of already formatted cells.

        Raises
        ------
        ValueError
            If a row has another number of cells than the header.
        """
        lines = [_row(header), "|" + "---|" * len(header)]
        for row in rows:
            if len(row) != len(header):
                raise ValueError(f"a table row has {len(row)} cells for {len(header)} columns")
            lines.append(_row(row))
        self._blocks.append("\n".join(lines))
        return self

    def parameters(
        self,
        sets: Mapping[str, Mapping[str, float]],
        names: Mapping[str, str],
        spec: str = ".4g",
    ) -> Report:
        """A parameter table: one column per parameter, one row per labelled set of values.

        Parameters
        ----------
        sets : mapping
            ``{row label: {parameter: value}}``, e.g. the paper's and this run's.
        names : mapping
            ``{parameter: column header}``, in column order.
        spec : str
            Format of the values.
        """
        rows = [[label, *(fmt(v[k], spec) for k in names)] for label, v in sets.items()]
        return self.table(["", *names.values()], rows)

    def figures(
        self,
        files: Mapping[str, str],
        captions: Mapping[str, str] | None = None,
        *,
        heading: str | None = "Figures",
    ) -> Report:
        """Embed figures ``{key: file name beside the report}``, each with its caption if given."""
        if heading:
            self.section(heading)
        for key, file in files.items():
            text = captions[key] if captions else key
            self._blocks.append(f"![{text}]({file})")
            if captions:
                self._blocks.append(f"*{text}*")
        return self

    def markdown(self) -> str:
        """The report as Markdown text (blocks separated by blank lines)."""
        return "\n\n".join(self._blocks) + "\n"

    def write(
        self,
        out: str | os.PathLike,
        results: Mapping,
        *,
        results_name: str = "results.json",
        report_name: str = "report.md",
    ) -> Path:
        """Write ``results`` as JSON and the report beside it in the folder ``out``.

        The Markdown is rendered first, so that an error leaves both files as they were;
        each file is then written atomically.

        Returns
        -------
        Path
            The report file.
        """
        text = self.markdown()
        out = Path(out)
        write_json(out / results_name, results)
        with atomic_write(out / report_name) as tmp:
            tmp.write_text(text, encoding="utf-8")
        return out / report_name
