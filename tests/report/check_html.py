"""Open an HTML page in headless Chromium and check it as a reader would see it.

    python check_html.py PAGE.html SCREENSHOT.png [--expect-failure]

Fails (exit 1) when the page logs anything to the console (the pipeline's
report has no script of its own, so every message is an error: an exception,
a resource that did not load), when one of its images did not load, when it
refers to any file or URL outside itself, or when the screenshot is blank
(nearly one colour). With --expect-failure the page must fail (a negative
control: the checks can fail).
"""

import os
import re
import shutil
import subprocess
import sys
import tempfile

from PIL import Image

# Reports how many images the page has and how many did not load, once loaded.
PROBE = (
    "<script>window.addEventListener('load', function () {"
    " var i = Array.prototype.slice.call(document.images);"
    " var b = i.filter(function (x) { return !(x.complete && x.naturalWidth > 0); }).length;"
    " console.log('bricklay-probe images=' + i.length + ' broken=' + b); });</script>"
)
CONSOLE = re.compile(r':CONSOLE(?::|\()\d*\)?\] "(.*)", source: ')


def chromium():
    for name in ("chromium", "chromium-browser", "google-chrome"):
        path = shutil.which(name)
        if path:
            return path
    sys.exit("check_html: no chromium on PATH")


def check(page, screenshot):
    """The problems found (an empty list: the page passes)."""
    problems = []
    html = open(page, encoding="utf-8").read()
    for ref in re.findall(r'(?:src|href)="([^"]*)"', html):
        if not ref.startswith("data:") and not ref.startswith("#"):
            problems.append(f"refers to {ref[:80]!r}, outside the page")
    with tempfile.TemporaryDirectory() as tmp:
        probed = os.path.join(tmp, "page.html")
        with open(probed, "w", encoding="utf-8") as f:
            f.write(html.replace("</body>", PROBE + "</body>", 1))
        run = subprocess.run(
            [chromium(), "--headless", "--no-sandbox", "--disable-gpu", "--hide-scrollbars",
             "--enable-logging=stderr", "--v=0", f"--user-data-dir={tmp}/profile",
             f"--screenshot={screenshot}", "--window-size=1200,2400", "file://" + probed],
            capture_output=True, text=True, timeout=120)
    if run.returncode != 0:
        problems.append(f"chromium exited {run.returncode}: {run.stderr[-500:]}")
    messages = CONSOLE.findall(run.stderr)
    probes = [m for m in messages if m.startswith("bricklay-probe ")]
    for m in messages:
        if not m.startswith("bricklay-probe "):
            problems.append(f"console: {m}")
    if len(probes) != 1:
        problems.append(f"the load probe reported {len(probes)} times (expected once)")
    else:
        images, broken = (int(v) for v in re.findall(r"=(\d+)", probes[0]))
        if images == 0:
            problems.append("no image on the page")
        if broken:
            problems.append(f"{broken} of {images} images did not load")
    if not os.path.exists(screenshot):
        problems.append("no screenshot was written")
    else:
        img = Image.open(screenshot).convert("RGB")
        colours = img.getcolors(maxcolors=1 << 20) or []
        top = max((n for n, _ in colours), default=0)
        share = top / (img.width * img.height)
        if len(colours) < 50 or share > 0.98:
            problems.append(f"blank screenshot: {len(colours)} colours, the commonest covers {share:.1%}")
    return problems


def main():
    args = [a for a in sys.argv[1:] if not a.startswith("--")]
    expect_failure = "--expect-failure" in sys.argv
    page, screenshot = args
    problems = check(page, screenshot)
    if expect_failure:
        if not problems:
            sys.exit(f"FAIL {page}: the negative control passed every check")
        print(f"ok {page}: rejected as expected ({'; '.join(problems)})")
        return
    if problems:
        sys.exit(f"FAIL {page}:\n  " + "\n  ".join(problems))
    print(f"ok {page}: opens with no console message, every image loaded, screenshot not blank")


if __name__ == "__main__":
    main()
