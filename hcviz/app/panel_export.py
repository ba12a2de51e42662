"""The "Export" panel folder: the regions GeoJSON and summary JSON, a PNG of the view, and the
analysis for Foxglove or rerun — each written into the export folder beside the recording and sent
to the browser that asked."""

from __future__ import annotations

from io import BytesIO
from pathlib import Path
from typing import Any

import numpy as np
import viser

from hcviz.app.state import AppState
from hcviz.errors import HcvizError


def download(event: Any, filename: str, content: bytes) -> None:
    """Send ``content`` as a download to the browser a GUI event came from (none: nothing)."""
    client = getattr(event, "client", None)
    if client is not None:
        client.send_file_download(filename, content)


class ExportPanel:
    """The "Export" folder."""

    def __init__(self, gui: viser.GuiApi, server: viser.ViserServer, state: AppState) -> None:
        self.server = server
        self.state = state
        with gui.add_folder("Export", order=6):
            self.export_regions = gui.add_button("Regions GeoJSON")
            self.export_summary = gui.add_button("Summary JSON")
            self.export_png = gui.add_button("PNG of the view")
            self.export_foxglove = gui.add_button(
                "Foxglove MCAP",
                hint="Regions, tables, chair clusters and density as a sidecar MCAP to open beside the recording",
            )
            self.export_rerun = gui.add_button("rerun .rrd", hint="The same entities on a rerun timeline")
            self.md_export = gui.add_markdown("")
        self._wire()

    def _wire(self) -> None:
        st = self.state
        Click = viser.GuiEvent[viser.GuiButtonHandle]

        @self.export_regions.on_click
        def _(e: Click) -> None:
            paths = st.export_files()
            self.md_export.content = f"wrote `{paths['regions']}`"
            download(e, "regions.geojson", paths["regions"].read_bytes())

        @self.export_summary.on_click
        def _(e: Click) -> None:
            paths = st.export_files()
            self.md_export.content = f"wrote `{paths['summary']}`"
            download(e, "summary.json", paths["summary"].read_bytes())

        @self.export_png.on_click
        def _(e: Click) -> None:
            self.export_view_png(e.client)

        @self.export_foxglove.on_click
        def _(e: Click) -> None:
            self.export_for_tool(e, "foxglove")

        @self.export_rerun.on_click
        def _(e: Click) -> None:
            self.export_for_tool(e, "rerun")

    def export_for_tool(self, event: Any, fmt: str) -> Path | None:
        """Write the current analysis as a Foxglove sidecar MCAP or a rerun .rrd into the export
        folder (hcviz.export) and send it as a download; a missing SDK is one notification."""
        from hcviz.export import export_app_state

        try:
            path = export_app_state(self.state, fmt)
        except HcvizError as exc:
            self.state.notify("error", str(exc))
            return None
        self.md_export.content = f"wrote `{path}`"
        download(event, path.name, path.read_bytes())
        return path

    def export_view_png(self, client: viser.ClientHandle | None) -> Path | None:
        """Render the client's view to a PNG (saved in the export folder and sent to the browser)."""
        from PIL import Image

        from hcviz.io_util import atomic_write_bytes

        if client is None:
            clients = list(self.server.get_clients().values())
            if not clients:
                return None
            client = clients[0]
        img = client.get_render(height=720, width=1280, transport_format="png", timeout=20.0)
        buf = BytesIO()
        Image.fromarray(np.asarray(img)).save(buf, format="PNG")
        out = self.state.export_dir() / "view.png"
        atomic_write_bytes(out, buf.getvalue())
        self.md_export.content = f"wrote `{out}`"
        client.send_file_download("view.png", buf.getvalue())
        return out
