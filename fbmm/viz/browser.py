"""Open replays in headless Chromium (Debian's ``chromium`` + ``chromium-driver``) through Selenium.

Used by the browser test and to make the documentation's screenshots. Chromium renders WebGL in software
(SwiftShader), so this works on machines without a GPU or display. Nothing is downloaded: the browser and the
driver must be the system's ``/usr/bin/chromium`` and ``/usr/bin/chromedriver``.
"""

from __future__ import annotations

import contextlib
import os
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

from ..errors import ParameterError
from ..files import atomic_write, output_file

__all__ = [
    "CHROMEDRIVER",
    "CHROMIUM",
    "CHROMIUM_ARGS",
    "SCENE_MESHES_JS",
    "browser_missing",
    "headless_chromium",
    "open_replay",
    "screenshot_replay",
]

#: The system browser and its WebDriver (Debian packages ``chromium`` and ``chromium-driver``).
CHROMIUM = Path("/usr/bin/chromium")
CHROMEDRIVER = Path("/usr/bin/chromedriver")
#: Command-line switches: headless, no sandbox (root in containers), software WebGL, no background traffic.
CHROMIUM_ARGS = (
    "--headless=new",
    "--no-sandbox",
    "--disable-gpu",
    "--use-angle=swiftshader",
    "--enable-unsafe-swiftshader",
    "--disable-background-networking",
)

#: JavaScript returning the slash-joined scene paths of every mesh/line below ``/meshcat``, walking
#: ``viewer.scene``; the unnamed object leaf meshcat puts below each scene node is stripped, so a geometry
#: set at ``robot/visuals/arm_0`` is reported as ``"robot/visuals/arm_0"``.
SCENE_MESHES_JS = """
const out = [];
window.viewer.scene.traverse(o => {
    if (!(o.isMesh || o.isLine)) { return; }
    const names = [];
    for (let n = o; n && n !== window.viewer.scene; n = n.parent) { names.unshift(n.name); }
    if (names[0] !== "meshcat") { return; }
    const leaf = names[names.length - 1];
    if (leaf === "<object>" || leaf === "") { names.pop(); }
    out.push(names.slice(1).join("/"));
});
return out;
"""

_READY_JS = """
const v = window.viewer;
if (!v || !v.animator || document.readyState !== "complete") { return -1; }
if (v.animator.actions.length === 0) { return -1; }
let n = 0;
v.scene.traverse(o => { if (o.isMesh || o.isLine) { n += 1; } });
return n;
"""


def browser_missing() -> str | None:
    """Say why headless Chromium cannot be used here, or return None when it can.

    Returns:
        str or None: A reason such as ``"/usr/bin/chromium not found (apt-get install chromium)"``.
    """
    for path, package in ((CHROMIUM, "chromium"), (CHROMEDRIVER, "chromium-driver")):
        if not path.exists():
            return f"{path} not found (apt-get install {package})"
    try:
        import selenium  # noqa: F401
    except ImportError:
        return "selenium is not installed (pip install 'fbmm[dev]')"
    return None


@contextlib.contextmanager
def headless_chromium(size: tuple[int, int] = (800, 600)) -> Iterator[Any]:
    """Start headless Chromium with browser-console logging; always quit it afterwards.

    Args:
        size: Viewport ``(width, height)`` [CSS px] (device scale factor 1, so screenshots have this many pixels).

    Yields:
        selenium.webdriver.Chrome: The driver; ``driver.get_log("browser")`` returns the console messages.
    """
    reason = browser_missing()
    if reason is not None:
        raise RuntimeError(f"headless Chromium unavailable: {reason}")
    width, height = _check_size(size)
    # Selenium (extra "dev") drives the system's Chromium; imported only when a browser is asked for:
    from selenium import webdriver
    from selenium.webdriver.chrome.options import Options
    from selenium.webdriver.chrome.service import Service

    options = Options()
    options.binary_location = str(CHROMIUM)
    for arg in CHROMIUM_ARGS:
        options.add_argument(arg)
    options.add_argument(f"--window-size={width},{height + 200}")
    options.set_capability("goog:loggingPrefs", {"browser": "ALL"})
    driver = webdriver.Chrome(service=Service(executable_path=str(CHROMEDRIVER)), options=options)
    try:
        driver.execute_cdp_cmd("Emulation.setDeviceMetricsOverride",
                               {"width": width, "height": height, "deviceScaleFactor": 1, "mobile": False})
        yield driver
    finally:
        driver.quit()


def _check_size(size: tuple[int, int]) -> tuple[int, int]:
    try:
        width, height = (int(v) for v in size)
    except (TypeError, ValueError):
        raise ParameterError("size", size, "(width, height) in pixels") from None
    if not (16 <= width <= 8192 and 16 <= height <= 8192):
        raise ParameterError("size", size, "(width, height) in pixels, each in [16, 8192]")
    return width, height


def open_replay(driver: Any, html_path: str | os.PathLike[str], *, timeout: float = 60.0,
                settle: float = 0.5) -> int:
    """Load a replay from ``file://`` and wait until its scene and animation are in place.

    The page replays its inlined commands asynchronously, so "ready" means: the document is loaded, the
    animator has actions and the number of meshes has not changed for ``settle`` seconds.

    Args:
        driver: A Selenium driver, e.g. from :func:`headless_chromium`.
        html_path: The replay file.
        timeout: Give up after this long [s].
        settle: How long the mesh count must stay constant [s].

    Returns:
        int: The number of meshes and lines in the scene.
    """
    path = Path(os.fspath(html_path)).expanduser().resolve()
    if not path.is_file():
        raise ParameterError("html_path", str(html_path), "an existing replay file")
    driver.get(path.as_uri())
    deadline = time.monotonic() + timeout
    last, since = -2, time.monotonic()
    while time.monotonic() < deadline:
        count = int(driver.execute_script(_READY_JS))
        now = time.monotonic()
        if count != last:
            last, since = count, now
        elif count > 0 and now - since >= settle:
            return count
        time.sleep(0.05)
    raise TimeoutError(f"replay {path} did not finish loading within {timeout:g} s (meshes: {last})")


def screenshot_replay(html_path: str | os.PathLike[str], png_path: str | os.PathLike[str],
                      size: tuple[int, int] = (800, 600), *, play_time: float = 1.0,
                      hide_controls: bool = True, timeout: float = 60.0) -> Path:
    """Open a replay in headless Chromium, let it play, and save a PNG screenshot (atomically).

    Args:
        html_path: The replay file (from :func:`fbmm.viz.write_replay`).
        png_path: Output PNG; missing parent directories are created.
        size: Image ``(width, height)`` [px].
        play_time: How long the animation plays after loading before the shot [s].
        hide_controls: Hide meshcat's control panel ("Open Controls" bar).
        timeout: Page-load timeout [s].

    Returns:
        pathlib.Path: The absolute path of the PNG written.
    """
    if not play_time >= 0:
        raise ParameterError("play_time", play_time, "a non-negative duration [s]")
    out = Path(os.fspath(png_path)).expanduser().resolve()
    output_file(out, "png_path")
    with headless_chromium(size) as driver:
        open_replay(driver, html_path, timeout=timeout)
        if hide_controls:
            driver.execute_script("window.viewer.gui.domElement.style.display = 'none';")
        time.sleep(play_time)
        png = driver.get_screenshot_as_png()
    return atomic_write(out, png)
