"""A picture of the simulated worlds: the pusher (III-B) and the arena (III-A), drawn from above.

Drawing stays out of the physics (as pymunk keeps ``debug_draw`` apart): these functions read
what a world reports, its public settings and the ``info`` dict of its last ``reset`` or
``step``, and never touch its pymunk space. They draw with Pillow and return an RGB
:class:`PIL.Image.Image`; :func:`rgb_array` turns one into the ``(height, width, 3)`` uint8
array of Gymnasium's ``render_mode="rgb_array"``.

* Pusher: the view follows the robot along its line (ticks every 10 cm show it moving); the
  robot's body, both arms (dark and thick when lowered, pale when raised), the sonar beam up to
  its last echo (pale when there is none), the object at its pose, and the push counts per class
  with the side the observer rewards.
* Arena: the circular arena, the agent at its centre with its distance ray up to the first hit,
  the pole and the slanted wall (the rewarded one outlined).

On a step with a reward the frame gets a green border and "+1 reward", with a penalty a red one
and "-1 penalty".
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt
from PIL import Image, ImageDraw, ImageFont

from sensorimotor.adapters.sim.arena import ArenaWorld
from sensorimotor.adapters.sim.pusher import PusherWorld
from sensorimotor.adapters.world import Info, World

__all__ = ["Caption", "draw_arena", "draw_pusher", "draw_world", "rgb_array"]

SIZE = (320, 240)
"""Default picture size in pixels (width, height)."""
_BAR = 34
"""Height of the text bar under the world, in pixels."""
_VIEW_CM = 64.0
"""Width of the pusher's view in cm."""
_Y_MIN_CM = -6.0

_BACKGROUND = (238, 238, 232)
_TABLE = (222, 204, 170)
_TRACK = (120, 120, 120)
_ROBOT = (40, 64, 120)
_ARM_DOWN = (20, 30, 60)
_ARM_UP = (150, 160, 185)
_BEAM = (240, 140, 20)
_BEAM_NONE = (245, 200, 150)
_TEXT = (20, 20, 20)
_REWARD = (30, 160, 60)
_PENALTY = (210, 40, 40)
_OBJECT_COLOURS = {
    "can": (170, 40, 40),
    "small can": (200, 90, 60),
    "large can": (120, 30, 60),
    "box": (150, 100, 40),
    "triangle": (60, 120, 90),
}


@dataclass(frozen=True)
class Caption:
    """What the text bar says: the step number, the action taken, how it was chosen."""

    step: int | None = None
    action: str | None = None
    mode: str | None = None
    feedback: int = 0


def rgb_array(image: Image.Image) -> npt.NDArray[np.uint8]:
    """The picture as a ``(height, width, 3)`` uint8 array."""
    return np.asarray(image.convert("RGB"), dtype=np.uint8).copy()


def draw_world(world: World, info: Info, caption: Caption | None = None) -> Image.Image:
    """The picture of ``world`` (a pusher or an arena) in the state ``info`` describes."""
    if isinstance(world, PusherWorld):
        return draw_pusher(world, info, caption)
    if isinstance(world, ArenaWorld):
        return draw_arena(world, info, caption)
    raise ValueError(f"no picture for the world {world.name!r}; allowed: pusher, arena")


def _font() -> ImageFont.ImageFont | ImageFont.FreeTypeFont:
    return ImageFont.load_default()


def _frame(size: tuple[int, int]) -> tuple[Image.Image, ImageDraw.ImageDraw]:
    width, height = size
    if width < 160 or height < 120:
        raise ValueError(f"picture size {width}x{height}; allowed: at least 160x120")
    image = Image.new("RGB", size, _BACKGROUND)
    return image, ImageDraw.Draw(image)


def _finish(
    image: Image.Image, draw: ImageDraw.ImageDraw, caption: Caption | None, lines: list[str]
) -> Image.Image:
    width, height = image.size
    top = height - _BAR
    draw.rectangle((0, top, width, height), fill=(250, 250, 250))
    draw.line((0, top, width, top), fill=_TRACK)
    font = _font()
    head = []
    if caption is not None:
        if caption.step is not None:
            head.append(f"step {caption.step:,}")
        if caption.action is not None:
            head.append(caption.action)
        if caption.mode is not None:
            head.append(f"[{caption.mode}]")
    text = "  ".join(head)
    draw.text((4, top + 3), text, fill=_TEXT, font=font)
    for i, line in enumerate(lines[:2]):
        draw.text((4, top + 3 + 11 * (i + 1)), line, fill=_TEXT, font=font)
    feedback = caption.feedback if caption is not None else 0
    if feedback:
        colour = _REWARD if feedback > 0 else _PENALTY
        label = "+1 reward" if feedback > 0 else "-1 penalty"
        draw.rectangle((0, 0, width - 1, top - 1), outline=colour, width=4)
        box = draw.textbbox((0, 0), label, font=font)
        w = box[2] - box[0]
        draw.rectangle((width - w - 14, 6, width - 6, 22), fill=colour)
        draw.text((width - w - 10, 8), label, fill=(255, 255, 255), font=font)
    return image


# -- the pusher ---------------------------------------------------------------------------
def draw_pusher(
    world: PusherWorld,
    info: Info,
    caption: Caption | None = None,
    size: tuple[int, int] = SIZE,
) -> Image.Image:
    """The pusher from above, the view centred on the robot (module docstring)."""
    image, draw = _frame(size)
    width, height = size
    scale = width / _VIEW_CM
    geo = world.geometry
    robot_x = float(info.get("robot_x", 0.0))
    x0 = robot_x - _VIEW_CM / 2
    top = height - _BAR

    def px(x: float, y: float) -> tuple[float, float]:
        return ((x - x0) * scale, top - (y - _Y_MIN_CM) * scale)

    table_y = geo.arm_reach_cm[0] - 4.0
    draw.rectangle((0, 0, width, px(0.0, table_y)[1]), fill=_TABLE)
    draw.line((0, px(0, 0)[1], width, px(0, 0)[1]), fill=_TRACK, width=1)
    first_tick = math.floor(x0 / 10.0) * 10
    for tick in range(int(first_tick), int(x0 + _VIEW_CM) + 10, 10):
        tx, ty = px(float(tick), 0.0)
        draw.line((tx, ty - 3, tx, ty + 3), fill=_TRACK)

    # the sonar beam, from the sensor on the robot's axis straight ahead
    raw = [float(r) for r in info.get("raw") or []]
    echo = raw[-1] if raw else math.inf
    reach = echo if math.isfinite(echo) else world.sonar.max_range_cm
    colour = _BEAM if math.isfinite(echo) else _BEAM_NONE
    draw.line((*px(robot_x, 1.0), *px(robot_x, 1.0 + reach)), fill=colour, width=2)
    if math.isfinite(echo):
        ex, ey = px(robot_x, 1.0 + echo)
        draw.ellipse((ex - 3, ey - 3, ex + 3, ey + 3), outline=_BEAM, width=2)

    # the object at its pose
    pose = info.get("object_pose")
    label = str(info.get("placed") or info.get("object"))
    spec = world.catalogue.get(label)  # a world's own shapes (PusherWorld(objects=...))
    if pose is not None and spec is not None:
        ox, oy, angle = (float(v) for v in pose)
        fill = _OBJECT_COLOURS.get(label, (90, 90, 90))
        if spec.is_round:
            cx, cy = px(ox, oy)
            r = spec.radius * scale
            draw.ellipse((cx - r, cy - r, cx + r, cy + r), fill=fill, outline=_TEXT)
        else:
            c, s = math.cos(angle), math.sin(angle)
            points = [px(ox + c * vx - s * vy, oy + s * vx + c * vy) for vx, vy in spec.vertices]
            draw.polygon(points, fill=fill, outline=_TEXT)

    # the robot and its arms
    bx0, by0 = px(robot_x - 6.0, -4.0)
    bx1, by1 = px(robot_x + 6.0, 1.0)
    draw.rectangle((bx0, by1, bx1, by0), fill=_ROBOT)
    state = int(info.get("arm_state", 0))
    down = {"left": bool(state & 1), "right": bool(state & 2)}
    y0, y1 = geo.arm_reach_cm
    for side, sign in (("left", -1.0), ("right", 1.0)):
        x = robot_x + sign * geo.arm_offset_cm
        lowered = down[side]
        arm_colour = _ARM_DOWN if lowered else _ARM_UP
        draw.line((*px(x, 1.0), *px(x, y0)), fill=_ROBOT, width=2)
        draw.line(
            (*px(x, y0), *px(x, y1)),
            fill=arm_colour,
            width=max(2, round(2 * geo.arm_radius_cm * scale)) if lowered else 2,
        )

    pushed = info.get("pushed")
    if pushed is not None:  # taken away this step; the object drawn is the next one
        rule = getattr(world.observer, "rules", {}).get(pushed[0])
        verdict = (
            "" if rule is None else (" (correct)" if rule.direction == pushed[1] else " (wrong)")
        )
        draw.text((6, 6), f"{pushed[0]} pushed {pushed[1]}{verdict}", fill=_TEXT, font=_font())

    counts = info.get("push_counts") or {}
    rules = getattr(world.observer, "rules", {})
    parts = []
    for name, sides in counts.items():
        rule = rules.get(name)
        if rule is not None:
            right = sides.get(rule.direction, 0)
            parts.append(f"{name}->{rule.direction} {right}/{sum(sides.values())}")
    return _finish(image, draw, caption, ["pushed: " + ", ".join(parts)] if parts else [])


# -- the arena ----------------------------------------------------------------------------
def draw_arena(
    world: ArenaWorld,
    info: Info,
    caption: Caption | None = None,
    size: tuple[int, int] = SIZE,
) -> Image.Image:
    """The arena from above: the agent, its distance ray, the pole and the wall."""
    image, draw = _frame(size)
    width, height = size
    geo = world.geometry
    top = height - _BAR
    scale = (min(width, top) - 12) / (2 * geo.radius)
    cx, cy = width / 2, top / 2

    def px(x: float, y: float) -> tuple[float, float]:
        return (cx + x * scale, cy - y * scale)

    r = geo.radius * scale
    draw.ellipse((cx - r, cy - r, cx + r, cy + r), fill=_TABLE, outline=_TRACK, width=2)

    def polar(angle_deg: float, distance: float) -> tuple[float, float]:
        rad = math.radians(angle_deg)
        return px(distance * math.cos(rad), distance * math.sin(rad))

    rewarded = world.rewarded
    wall_ends = (
        polar(geo.wall_center_deg - geo.wall_width_deg / 2, geo.wall_near),
        polar(geo.wall_center_deg + geo.wall_width_deg / 2, geo.wall_far),
    )
    if rewarded == "wall":
        draw.line((*wall_ends[0], *wall_ends[1]), fill=_REWARD, width=7)
    draw.line((*wall_ends[0], *wall_ends[1]), fill=(90, 70, 50), width=4)

    pole_angle = float(info.get("pole_angle", -math.pi))
    px_, py_ = px(
        geo.pole_distance * math.cos(pole_angle), geo.pole_distance * math.sin(pole_angle)
    )
    pr = max(2.0, geo.pole_radius * scale)
    if rewarded == "pole":  # a green ring round the rewarded object
        ring = pr + 3
        draw.ellipse((px_ - ring, py_ - ring, px_ + ring, py_ + ring), outline=_REWARD, width=2)
    draw.ellipse((px_ - pr, py_ - pr, px_ + pr, py_ + pr), fill=(60, 60, 60))

    heading = float(info.get("heading", 0.0))
    raw = [float(v) for v in info.get("raw") or []]
    hit = raw[0] if raw and math.isfinite(raw[0]) else None
    reach = hit if hit is not None else geo.radius
    end = px(reach * math.cos(heading), reach * math.sin(heading))
    draw.line((cx, cy, *end), fill=_BEAM if hit is not None else _BEAM_NONE, width=2)
    draw.ellipse((cx - 6, cy - 6, cx + 6, cy + 6), fill=_ROBOT)
    nose = px(8 * math.cos(heading), 8 * math.sin(heading))
    draw.line((cx, cy, *nose), fill=(255, 255, 255), width=2)

    seen = info.get("object")
    lines = [f"sensor: {seen or 'background'}" + (f" at {hit:.0f}" if hit is not None else "")]
    return _finish(image, draw, caption, lines)
