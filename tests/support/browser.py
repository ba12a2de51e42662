"""Driving the app in headless Chromium (Playwright, sync API) — shared by the browser tests and
the benchmark. Never calls ``playwright install``: it uses the system's Chromium (``$HCVIZ_CHROMIUM``,
else ``chromium`` on the PATH, else /usr/bin/chromium)."""

from __future__ import annotations

import os
import shutil
from contextlib import contextmanager
from pathlib import Path
from typing import Any

CHROMIUM = os.environ.get("HCVIZ_CHROMIUM") or shutil.which("chromium") or "/usr/bin/chromium"
CHROMIUM_ARGS = [
    "--no-sandbox",
    "--disable-gpu",
    "--disable-background-networking",
    "--disable-component-update",
    "--disable-sync",
    "--no-first-run",
    "--disable-quic",
]

# Mark the number input of the slider whose label is ``label`` with data-hc="<label>".
_JS_MARK_INPUT = """(label) => {
  for (const l of document.querySelectorAll('label')) {
    if (l.textContent.trim() !== label) continue;
    let row = document.getElementById(l.htmlFor);
    for (let i = 0; i < 8 && row; i++) {
      row = row.parentElement;
      const inp = row && row.querySelector('input.mantine-NumberInput-input');
      if (inp) { inp.setAttribute('data-hc', label); return true; }
    }
  }
  return false;
}"""

# Set a marked number input to ``value`` as a user's typing does (React's value setter + input
# event), then resolve with the milliseconds until the "regions: N" line differs from ``before``.
_JS_SET_AND_TIME = """async ({label, value, before, timeoutMs, which}) => {
  const inp = document.querySelector(`[data-hc="${label}"]`);
  if (!inp) throw new Error('no input for ' + label);
  const re = new RegExp('^' + which + ': \\\\d+$');
  const line = () => {
    for (const p of document.querySelectorAll('p')) {
      const t = p.textContent.trim();
      if (re.test(t)) return t;
    }
    return null;
  };
  const t0 = performance.now();
  const setter = Object.getOwnPropertyDescriptor(HTMLInputElement.prototype, 'value').set;
  setter.call(inp, String(value));
  inp.dispatchEvent(new Event('input', {bubbles: true}));
  return await new Promise((resolve, reject) => {
    const done = () => { const t = line(); if (t !== null && t !== before) { obs.disconnect(); resolve([performance.now() - t0, t]); return true; } return false; };
    const obs = new MutationObserver(done);
    obs.observe(document.body, {subtree: true, childList: true, characterData: true});
    if (done()) return;
    setTimeout(() => { obs.disconnect(); reject(new Error('timeout waiting for the regions line')); }, timeoutMs);
  });
}"""

_JS_REGIONS_LINE = """(which) => {
  const re = new RegExp('^' + which + ': \\\\d+$');
  for (const p of document.querySelectorAll('p')) {
    const t = p.textContent.trim();
    if (re.test(t)) return t;
  }
  return null;
}"""

# Event-loop lag probe: the longest gap between 50 ms timer ticks since installed.
_JS_LAG_INSTALL = """() => { window.__hcLag = 0; let last = performance.now();
  window.__hcLagTimer = setInterval(() => { const now = performance.now();
    window.__hcLag = Math.max(window.__hcLag, now - last - 50); last = now; }, 50); }"""


@contextmanager
def chromium(headless: bool = True):
    """A headless system Chromium; Playwright gives each launch a fresh temporary user-data dir."""
    from playwright.sync_api import sync_playwright

    with sync_playwright() as p:
        browser = p.chromium.launch(executable_path=CHROMIUM, args=CHROMIUM_ARGS, headless=headless)
        try:
            yield browser
        finally:
            browser.close()


def open_page(
    browser: Any, url: str, *, width: int = 1400, height: int = 900, timeout_s: float = 90.0
) -> Any:
    """A new page (own context: own camera) on the app, once its GUI is there; collects errors."""
    ctx = browser.new_context(viewport={"width": width, "height": height})
    page = ctx.new_page()
    page.hc_errors = []  # type: ignore[attr-defined]
    page.on("pageerror", lambda exc: page.hc_errors.append(f"pageerror: {exc}"))
    page.on(
        "console", lambda msg: page.hc_errors.append(f"console: {msg.text}") if msg.type == "error" else None
    )
    page.goto(url)
    page.get_by_text("regions:", exact=False).first.wait_for(timeout=timeout_s * 1000)
    return page


def regions_line(page: Any, which: str = "regions") -> str | None:
    """The page's 'regions: N' line (or 'expanded regions: N' with ``which``)."""
    return page.evaluate(_JS_REGIONS_LINE, which)


def mark_slider_input(page: Any, label: str) -> Any:
    """The number input beside the slider labelled ``label`` (a locator)."""
    if not page.evaluate(_JS_MARK_INPUT, label):
        raise LookupError(f"no slider labelled {label!r} in the page")
    return page.locator(f'[data-hc="{label}"]')


def set_slider_and_time(
    page: Any, label: str, value: float, timeout_s: float = 20.0, which: str = "regions"
) -> tuple[float, str]:
    """Type ``value`` into a slider's number box; ms until the page's '<which>: N' line changed
    (``which`` is 'regions' or 'expanded regions'), and the new line."""
    mark_slider_input(page, label)
    before = regions_line(page, which)
    ms, line = page.evaluate(
        _JS_SET_AND_TIME,
        {
            "label": label,
            "value": value,
            "before": before,
            "timeoutMs": int(timeout_s * 1000),
            "which": which,
        },
    )
    return float(ms), str(line)


def input_by_label(page: Any, label: str) -> Any:
    """The GUI text/number input in the row labelled exactly ``label`` (a locator)."""
    found = page.evaluate(
        """(label) => {
      for (const l of document.querySelectorAll('label')) {
        if (l.textContent.trim() !== label) continue;
        let row = l;
        for (let i = 0; i < 8 && row; i++) {
          row = row.parentElement;
          const inp = row && row.querySelector('input:not([type=hidden]), textarea');
          if (inp) { inp.setAttribute('data-hc-input', label); return true; }
        }
      }
      return false;
    }""",
        label,
    )
    if not found:
        raise LookupError(f"no input labelled {label!r} in the page")
    return page.locator(f'[data-hc-input="{label}"]')


def install_lag_probe(page: Any) -> None:
    page.evaluate(_JS_LAG_INSTALL)


def read_lag_ms(page: Any) -> float:
    return float(page.evaluate("() => window.__hcLag"))


def close_notifications(page: Any) -> None:
    """Close the notifications in the top left (e.g. 'Software WebGL rendering detected')."""
    for btn in page.locator(".mantine-Notification-closeButton").all():
        try:
            btn.click(timeout=2000)
        except Exception:
            pass


def screenshot(page: Any, path: Path) -> Path:
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    page.screenshot(path=str(path))
    return path
