"""The project's fiducial marker as a printable SVG at its true size, drawn from `MarkerAppearance`.

``marker_svg(marker)`` returns the document (text; no file is written here). Its ``width``, ``height`` and
``viewBox`` are in millimetres (one user unit = 1 mm), so printing it at 100 % gives the marker's true size:

- ``#quiet-zone``: white disc of radius ``ring_radius_m`` (18 mm by default), the quiet zone that separates the
  marker from its surroundings;
- ``#black-disc``: black disc of radius ``disc_radius_m`` (12.5 mm);
- ``#x-corner``: in the black disc, the two white quadrants of radius ``x_corner_radius_m`` (7 mm) with a b > 0
  (a to the right, b up on the page), which make the central X-corner whose saddle point is the marker's centre;
- outside the quiet zone: a dashed cutting guide 2 mm beyond it, the dimensions as a caption, and a 50 mm scale
  bar with 10 mm ticks to check the print's scale.

``docs/marker.svg`` is this function's output for the default marker (``tests/core/vision/test_marker_svg.py``
checks both the file and its dimensions against `MarkerAppearance` and the renderer's ``MarkerGeometry``).
Regenerate it with ``python -m rt_pipeline.core.vision.marker_svg > docs/marker.svg``. Pure: text only.
"""

from __future__ import annotations

from rt_pipeline.core.vision.tracker import MarkerAppearance

#: the page's least width (mm); a larger marker widens it to the cutting guide plus 10 mm each side
MIN_PAGE_WIDTH_MM = 100.0
#: the dashed cutting guide, this far outside the quiet zone (mm)
CUT_MARGIN_MM = 2.0
#: the scale bar's length (mm)
SCALE_BAR_MM = 50.0

_FONT = 'font-family="Helvetica, Arial, sans-serif" text-anchor="middle" fill="#000000"'


def _mm(x_m: float) -> float:
    """Metres to millimetres, rounded to 1 um (so that 0.007 m prints as 7)."""
    return round(x_m * 1000.0, 3)


def _n(x: float) -> str:
    return f"{x:g}"


def marker_svg(marker: MarkerAppearance | None = None) -> str:
    """The SVG document of ``marker`` (default: the project's marker) at true size, in mm (see the module)."""
    g = marker or MarkerAppearance()
    R, rd, rx = _mm(g.ring_radius_m), _mm(g.disc_radius_m), _mm(g.x_corner_radius_m)
    rc = R + CUT_MARGIN_MM
    W = max(MIN_PAGE_WIDTH_MM, 2.0 * rc + 20.0)
    cx, cy = W / 2.0, 12.0 + rc  # the title above, the captions below
    # the two white quadrants with a b > 0 (a right, b up): upper right and lower left on the page (y down)
    wedges = (f"M {_n(cx)} {_n(cy)} L {_n(cx + rx)} {_n(cy)} A {_n(rx)} {_n(rx)} 0 0 0 {_n(cx)} {_n(cy - rx)} Z "
              f"M {_n(cx)} {_n(cy)} L {_n(cx - rx)} {_n(cy)} A {_n(rx)} {_n(rx)} 0 0 0 {_n(cx)} {_n(cy + rx)} Z")
    caption_y = cy + rc + 6.0
    bar_y = caption_y + 12.0
    H = bar_y + 20.0
    x0 = cx - SCALE_BAR_MM / 2.0
    ticks = []
    for k in range(int(SCALE_BAR_MM // 10) + 1):
        x = x0 + 10.0 * k
        ticks.append(f'    <line x1="{_n(x)}" y1="{_n(bar_y - 1.5)}" x2="{_n(x)}" y2="{_n(bar_y + 1.5)}"/>')
        ticks.append(f'    <text x="{_n(x)}" y="{_n(bar_y + 5.0)}" font-size="2.2" {_FONT} stroke="none">'
                     f"{10 * k}</text>")
    dims = (f"white quiet zone \u00d8 {_n(2 * R)} mm \u00b7 black disc \u00d8 {_n(2 * rd)} mm \u00b7 "
            f"X-corner \u00d8 {_n(2 * rx)} mm")
    lines = [
        '<?xml version="1.0" encoding="UTF-8"?>',
        f'<svg xmlns="http://www.w3.org/2000/svg" width="{_n(W)}mm" height="{_n(H)}mm" '
        f'viewBox="0 0 {_n(W)} {_n(H)}">',
        "  <title>rt-pipeline fiducial marker, true size (1 unit = 1 mm)</title>",
        f'  <rect id="page" x="0" y="0" width="{_n(W)}" height="{_n(H)}" fill="#ffffff"/>',
        f'  <text x="{_n(cx)}" y="8" font-size="3" {_FONT}>rt-pipeline fiducial marker, true size</text>',
        f'  <circle id="cut-guide" cx="{_n(cx)}" cy="{_n(cy)}" r="{_n(rc)}" fill="none" stroke="#b0b0b0" '
        'stroke-width="0.2" stroke-dasharray="1 1"/>',
        f'  <circle id="quiet-zone" cx="{_n(cx)}" cy="{_n(cy)}" r="{_n(R)}" fill="#ffffff"/>',
        f'  <circle id="black-disc" cx="{_n(cx)}" cy="{_n(cy)}" r="{_n(rd)}" fill="#000000"/>',
        f'  <path id="x-corner" d="{wedges}" fill="#ffffff" data-radius="{_n(rx)}"/>',
        f'  <text id="dimensions" x="{_n(cx)}" y="{_n(caption_y)}" font-size="2.6" {_FONT}>{dims}</text>',
        f'  <text x="{_n(cx)}" y="{_n(caption_y + 4.5)}" font-size="2.6" {_FONT}>print at 100 % (no fit to page): '
        f"the bar below is {_n(SCALE_BAR_MM)} mm</text>",
        f'  <g id="scale-bar" stroke="#000000" stroke-width="0.3" data-length="{_n(SCALE_BAR_MM)}">',
        f'    <line x1="{_n(x0)}" y1="{_n(bar_y)}" x2="{_n(x0 + SCALE_BAR_MM)}" y2="{_n(bar_y)}"/>',
        *ticks,
        "  </g>",
        f'  <text x="{_n(cx)}" y="{_n(bar_y + 11.0)}" font-size="2.6" {_FONT}>dashed circle \u00d8 {_n(2 * rc)} mm: '
        "cut line (optional)</text>",
        f'  <text x="{_n(cx)}" y="{_n(bar_y + 15.5)}" font-size="2.6" {_FONT}>black ink on white matte paper, '
        "mounted flat (docs/MARKER.md)</text>",
        "</svg>",
    ]
    return "\n".join(lines) + "\n"


if __name__ == "__main__":
    print(marker_svg(), end="")
