"""The bunny experiment's figures (cf. the paper's Figs. 6 and 7) and the ROC curves."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from ... import evaluation as ev
from ...viz import Layer, plot_curves, plot_mesh, plot_panels
from .config import LABELS
from .mapping import MapRun
from .prepare import BunnyData

__all__ = ["figures"]

_VIEW = (20.0, -55.0)


def figures(out: Path, data: BunnyData, run: MapRun, threshold: float) -> dict[str, str]:
    """Draw every figure into ``out``; returns ``{key: file name}``.

    ``threshold`` (m²) is the variance above which GP cells were left out of the
    snapshots (it goes into a title).
    """
    scans, snaps = data.scans, run.snapshots
    figs = {}
    panels = []
    for t, s in enumerate(scans):
        old = np.concatenate([q.points for q in scans[:t]]) if t else np.zeros((0, 3))
        new = Layer(s.points, values=s.points[:, 1], size=0.8)
        panels.append((f"({t + 1}) {s.name}", [Layer(old, colour="0.75", size=0.6), new]))
    figs["hits"] = _panels(
        out,
        "fig_hits.png",
        panels,
        label="height y (m)",
        suptitle="Hit points: new scan coloured by height, earlier scans grey",
    )
    panels = [
        (f"after {s.name}", [Layer(sn["octomap"], values=sn["octomap"][:, 1], size=0.8)])
        for s, sn in zip(scans, snaps, strict=True)
    ]
    figs["octomap"] = _panels(
        out,
        "fig_octomap.png",
        panels,
        label="height y (m)",
        suptitle="OctoMap: occupied cells (p > 0.5) near the surface, coloured by height",
    )
    vmax = max(float(sn["gp_cell"][1].max(initial=0)) for sn in snaps)
    panels = [
        (f"after {s.name}", [Layer(sn["gp_cell"][0], values=sn["gp_cell"][1], size=0.8)])
        for s, sn in zip(scans, snaps, strict=True)
    ]
    figs["gp_cell"] = _panels(
        out,
        "fig_gp_cell.png",
        panels,
        label="variance (m²)",
        vmin=0.0,
        vmax=vmax,
        suptitle=f"GP map (cell updates): occupied cells, variance > {threshold:.2g} m² removed",
    )
    last = snaps[-1]
    allhits = np.concatenate([s.points for s in scans])
    panels = [("(a) all hit points", [Layer(allhits, colour="0.3", size=0.4)])]
    if "gp_block" in last:
        block = [Layer(last["gp_block"][0], values=last["gp_block"][1], size=0.8)]
        panels.append(("(b) block updates", block))
    cell = [Layer(last["gp_cell"][0], values=last["gp_cell"][1], size=0.8)]
    panels.append(("(c) cell updates", cell))
    figs["block_vs_cell"] = _panels(
        out,
        "fig_block_vs_cell.png",
        panels,
        label="variance (m²)",
        vmin=0.0,
        suptitle="Recursive block vs cell updates after four scans",
    )
    plot_mesh(
        run.meshes["gp_cell"],
        out / "fig_mesh.png",
        up="y",
        views=((20.0, -55.0), (20.0, 125.0)),
        title="GP mesh (cell updates), coloured by vertex variance",
    )
    figs["mesh"] = "fig_mesh.png"
    curves = [(LABELS[k], *ev.roc_curve(p, data.band.occupied)) for k, p in run.probs.items()]
    plot_curves(
        curves,
        out / "fig_roc.png",
        xlabel="false-positive rate",
        ylabel="true-positive rate",
        title="Occupancy ROC, band cells, after four scans",
        diagonal=True,
    )
    figs["roc"] = "fig_roc.png"
    return figs


def _panels(out: Path, name: str, panels: list, **kw) -> str:
    """Point panels of the bunny (y up, the paper's view) into ``out / name``; returns name."""
    plot_panels(panels, out / name, up="y", view=_VIEW, **kw)
    return name
