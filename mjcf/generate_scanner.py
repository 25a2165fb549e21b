"""Writes the scanner's 180 sites and rangefinders into marxbot.xml (MJCF has no loop for sensors).

Ray i points at angle -pi + i*2pi/180 in the robot frame (index 90 ahead, counter-clockwise).
Run `python mjcf/generate_scanner.py` after changing the count, height or range.
"""

import math
import re
from pathlib import Path

RAYS, HEIGHT, RANGE = 180, 0.11, 1.5
XML = Path(__file__).with_name("marxbot.xml")


def _block(text: str, tag: str, lines: list[str], indent: str) -> str:
    pattern = re.compile(rf"(<!-- {tag}:begin[^>]*-->\n)(.*?)(\s*<!-- {tag}:end -->)", re.S)
    return pattern.sub(
        lambda m: m.group(1) + "".join(indent + s + "\n" for s in lines) + m.group(3).lstrip("\n"),
        text,
    )


def render(text: str) -> str:
    sites, sensors = [], []
    for i in range(RAYS):
        a = -math.pi + i * 2 * math.pi / RAYS
        x, y = round(math.cos(a), 12) + 0.0, round(math.sin(a), 12) + 0.0
        sites.append(
            f'<site name="scan_{i:03d}" class="scan_ray" pos="0 0 {HEIGHT}" '
            f'zaxis="{x:.12g} {y:.12g} 0"/>'
        )
        sensors.append(f'<rangefinder name="scan_{i:03d}" site="scan_{i:03d}" cutoff="{RANGE}"/>')
    text = _block(text, "scanner", sites, " " * 6)
    return _block(text, "scanner-sensors", sensors, " " * 4)


if __name__ == "__main__":
    XML.write_text(render(XML.read_text()))
