"""The "Metrics" panel folder: region counts, the score against the reference regions (the
user's or the truth's, switched by a button) and the density peaks of the last analysis."""

from __future__ import annotations

import viser

from hcviz.app.panel_base import Guard
from hcviz.app.recompute import AppAnalysis
from hcviz.app.state import AppState

SCORE_TRUTH = "Score against truth references"
SCORE_MINE = "Score against my reference regions"


class MetricsPanel:
    """The "Metrics" folder (first, always in view)."""

    def __init__(self, gui: viser.GuiApi, state: AppState, guard: Guard) -> None:
        self.state = state
        self._guard = guard
        with gui.add_folder("Metrics", order=0):
            self.md_regions = gui.add_markdown("regions: 0")
            self.md_expanded = gui.add_markdown("expanded regions: 0")
            self.md_counts = gui.add_markdown("")
            self.md_score = gui.add_markdown("")
            self.score_truth: viser.GuiButtonHandle | None = None
            """Switches scoring to the truth's reference regions and back (only with a truth file)."""
            if state.truth_references:
                self.score_truth = gui.add_button(
                    SCORE_TRUTH,
                    hint="The simulator's reference regions (truth file beside the recording); "
                    "your own reference regions stay as they are",
                )
                self.score_truth.on_click(lambda _e: self.toggle_scoring())
            self.md_peaks = gui.add_markdown("")
        state.on("scoring", lambda _w: self.show_scoring())

    def show_analysis(self, a: AppAnalysis) -> None:
        c = a.reasoning.counts
        s = a.summary
        with self._guard.syncing():
            self.md_regions.content = f"regions: {a.n_regions}"
            self.md_expanded.content = f"expanded regions: {a.n_expanded}"
            self.md_counts.content = (
                "| | |\n|---|---|\n"
                f"| sweeps used | {len(a.sweep_ids)} |\n"
                f"| chair detections | {c.get('chair_detections', 0)} |\n"
                f"| chair clusters | {c.get('chair_clusters', 0)} |\n"
                f"| tabletops | {c.get('tabletops', 0)} |\n"
                f"| initial regions | {c.get('initial_regions', 0)} |\n"
                f"| person detections | {s['density']['person_detections']} |\n"
                f"| recompute | {a.seconds * 1000:.0f} ms |"
            )
            r = s["regions"]
            against = "truth references" if self.state.score_set == "truth" else "your reference regions"
            if "reference" in r:
                self.md_score.content = (
                    f"scored against: {against}  \n"
                    f"reference covered: {r['reference_covered']} / {r['reference']}  \n"
                    f"extra regions: {r['extra']}  \nmean IoU: {r['mean_iou']:.2f}"
                )
            elif self.state.truth_references:
                self.md_score.content = (
                    "reference covered: – (draw or import reference regions, or score against the truth's)"
                )
            else:
                self.md_score.content = "reference covered: – (draw or import reference regions)"
            if "usage" in s:
                self.md_score.content += (
                    f"  \nunused regions (hatched): {s['usage']['unused']} — {s['usage']['note']}"
                )
            d = s["density"]
            self.md_peaks.content = f"density peaks: {d['peaks']} — within {d['within']}, near {d['near']}, outside {d['outside']}"

    def toggle_scoring(self) -> None:
        """The score button: against the truth's reference regions (and show them), or back."""
        if self.state.score_set == "truth":
            self.state.set_score_set("mine")
        else:
            self.state.set_score_set("truth")
            self.state.set_layer("truth", True)  # show what the regions are scored against

    def show_scoring(self) -> None:
        if self.score_truth is not None:
            self.score_truth.label = SCORE_MINE if self.state.score_set == "truth" else SCORE_TRUTH
