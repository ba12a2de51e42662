"""What kind of place each final region is, in the app: the "Region labels" folder.

The labels are the analysis' (:func:`hcviz.analysis.labels.label_regions`, the same as
``regions.geojson``'s ``label``): computed with each recompute, then weighed again with the regions'
occupancy profiles once the recompute worker is idle (until then the evidence reads ``occupancy use
unknown``; :meth:`hcviz.app.recompute.RecomputeWorker.weigh_occupancy`); the regions layer colours each region by
its label (:data:`hcviz.app.scene.C_KINDS`, the legend here) and writes it on the region. Click a
final region (or pick it): the folder shows its label, confidence and evidence. A wrong label is
corrected by picking the true kind and "Save label correction": the kind is saved with the
reference regions (:meth:`hcviz.app.state.AppState.correct_label`), and the labels' score below
(accuracy over the regions that cover a reference region with a kind) follows.
"""

from __future__ import annotations

from typing import Any

import viser

from hcviz.analysis.labels import LABELS, RegionLabel
from hcviz.app.layers import Layers
from hcviz.app.panel_base import NO_REGION, RegionClicks, show_value
from hcviz.app.recompute import AppAnalysis
from hcviz.app.scene import C_KINDS, Z
from hcviz.app.state import AppState

HINT = "click a final region (or pick one) for its label and the evidence"


def legend_markdown() -> str:
    """The legend: a coloured square per kind."""
    return "  \n".join(
        f'<span style="color:#{r:02x}{g:02x}{b:02x}">■</span> {kind}' for kind, (r, g, b) in C_KINDS.items()
    )


def _shown(value: object) -> str:
    """An evidence value as the page shows it: a nested one (``occupancy``) as ``key value, …``."""
    if isinstance(value, dict):
        return ", ".join(f"{k} {'–' if v is None else v}" for k, v in value.items())
    return str(value)


def evidence_markdown(rid: str, lab: RegionLabel) -> str:
    """A region's label, confidence and evidence (its ``label_evidence``)."""
    ev = dict(lab.evidence)
    objects = ev.pop("objects", None)
    rule = ev.pop("rule", "")
    seen = (
        ", ".join(f"{k} ×{n}" for k, n in objects.items())
        if isinstance(objects, dict) and objects
        else "none"
    )
    rest = "; ".join(f"{k} {_shown(v)}" for k, v in ev.items())
    return (
        f"region **{rid}**: **{lab.label}** (confidence {lab.confidence:.2f})  \n"
        f"rule: {rule}  \nobjects: {seen}  \n{rest}"
    )


def score_markdown(scores: dict[str, object]) -> str:
    """The labels' score line (what the page shows)."""
    n = scores.get("regions_scored") or 0
    acc = scores.get("accuracy")
    if not n or not isinstance(acc, float):
        return "label accuracy: – (no reference region with a kind is covered)"
    return f"label accuracy: {acc:.0%} over {n} region(s) with a known kind"


class LabelsView(RegionClicks):
    """The "Region labels" panel folder of one app."""

    region: viser.GuiDropdownHandle[str]

    def __init__(self, server: viser.ViserServer, state: AppState, layers: Layers) -> None:
        self.server = server
        self.state = state
        self.click_z = Z["regions"]
        gui = server.gui
        with gui.add_folder("Region labels", order=5.5):
            self.legend = gui.add_markdown(legend_markdown())
            self.region = gui.add_dropdown("Labelled region", (NO_REGION,), initial_value=NO_REGION)
            self.md = gui.add_markdown(HINT)
            self.kind = gui.add_dropdown("True kind", LABELS, initial_value=LABELS[0])
            self.save = gui.add_button("Save label correction", disabled=True)
            self.score = gui.add_markdown(score_markdown({}))

        @self.region.on_update
        def _(_e: Any) -> None:
            self.show_region(None if self.region.value == NO_REGION else self.region.value)

        @self.save.on_click
        def _(_e: Any) -> None:
            self.correct()

        layers.analysis.region_click_handlers.append(self.click_event)
        state.on("analysis", lambda a: self.on_analysis(a))

    def on_analysis(self, a: AppAnalysis) -> None:
        ids = tuple(str(r.id) for r in a.reasoning.regions)
        keep = self.region.value if self.region.value in ids else NO_REGION
        if tuple(self.region.options) != (NO_REGION, *ids):  # unchanged options are not sent again
            self.region.options = (NO_REGION, *ids)
        show_value(self.region, keep)
        self.show_region(None if keep == NO_REGION else keep)
        self.score.content = score_markdown(a.label_scores)

    def show_region(self, rid: str | None) -> None:
        a = self.state.analysis
        lab = None if a is None or rid is None else a.labels.get(rid)
        if lab is None or rid is None:
            self.md.content = HINT
            self.save.disabled = True
            return
        self.md.content = evidence_markdown(rid, lab)
        show_value(self.kind, lab.label)
        self.save.disabled = False

    def correct(self) -> None:
        """Save the picked kind as the selected region's true kind (with the reference regions)."""
        rid = self.region.value
        if rid != NO_REGION:
            self.state.correct_label(rid, str(self.kind.value))
