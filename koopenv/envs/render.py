"""Rendering of the speed-advisory env: the paper's head-up display, the road ahead, a trace.

One frame (``640 x 400`` uint8 RGB) has three parts, drawn with pygame on an off-screen
surface (``SDL_VIDEODRIVER=dummy`` is set when no display is available, so ``rgb_array``
works headless):

* **HUD** (left): the paper's display. The inner circle shows the current speed [mph] and
  the action text, *slow down* / *maintain* / *speed up*, from the sign of
  ``target - current`` (``maintain`` within 1 mph); the outer ring is an arc proportional to
  ``target - current`` (clockwise, green, to speed up; counter-clockwise, amber, to slow
  down; full ring at 10 mph).
* **Road strip** (top right): the next 500 m: stop signs (red bars), traffic lights in
  their current phase, the speed limit, and the DP profile as a line.
* **Trace** (bottom right): the last 120 s of speed, displayed advisory and limit.
"""

from __future__ import annotations

import math
import os
from typing import Any

import numpy as np

from koopenv.units import MPS_PER_MPH

WIDTH, HEIGHT = 640, 400
"""Frame size [px]."""
MPH = 1.0 / MPS_PER_MPH
"""mph per m/s."""
MAINTAIN_BAND_MPH = 1.0
"""Within this difference the HUD says *maintain* [mph]."""
FULL_RING_MPH = 10.0
"""Difference that fills the outer ring [mph]."""
STRIP_AHEAD_M = 500.0
"""Road shown ahead of the car [m]."""
TRACE_S = 120.0
"""Time span of the speed trace [s]."""

_BG = (18, 22, 30)
_FG = (230, 230, 230)
_GREEN = (60, 200, 90)
_AMBER = (240, 170, 40)
_RED = (220, 50, 50)
_BLUE = (80, 160, 240)
_GREY = (110, 110, 120)
_PHASE = (_GREEN, _AMBER, _RED)


HISTORY_MAX = 600
"""Decision periods of speed history kept for the HUD's trace (the oldest 100 are dropped
when it is full)."""


def record_history(history: list[tuple[float, float, float, float]], fleet: Any,
                   i: int = 0) -> None:
    """Append env ``i``'s ``(t, v, displayed advisory, limit)`` to the HUD's trace history.

    :param history: the env's history list (bounded to :data:`HISTORY_MAX` entries)
    :param fleet: the env's :class:`koopenv.envs.fleet.Fleet`
    :param i: which env of the fleet
    """
    lim = fleet.limit_at(min(float(fleet.s[i]), fleet.length))
    history.append((float(fleet.t[i]), float(fleet.v[i]), float(fleet.v_adv[i]), lim))
    if len(history) > HISTORY_MAX:
        del history[:100]


def hud_text(v_mps: float, target_mps: float) -> str:
    """The HUD's action text for current speed and target [m/s]."""
    diff = (target_mps - v_mps) * MPH
    if diff > MAINTAIN_BAND_MPH:
        return "speed up"
    if diff < -MAINTAIN_BAND_MPH:
        return "slow down"
    return "maintain"


class HudRenderer:
    """Draws frames of one env of a :class:`~koopenv.envs.fleet.Fleet`.

    :param route: the route
    :param render_mode: ``"rgb_array"`` or ``"human"``
    :param fps: frame rate of the human window
    """

    def __init__(self, route: Any, render_mode: str, fps: int = 10) -> None:
        if render_mode != "human" and "DISPLAY" not in os.environ:
            os.environ.setdefault("SDL_VIDEODRIVER", "dummy")
        os.environ.setdefault("PYGAME_HIDE_SUPPORT_PROMPT", "1")
        import pygame

        self.pg = pygame
        pygame.font.init()
        self.route = route
        self.mode = render_mode
        self.fps = fps
        self.surface = pygame.Surface((WIDTH, HEIGHT))
        self.font = pygame.font.Font(None, 22)
        self.big = pygame.font.Font(None, 54)
        self.window = None
        self.clock = None

    def draw(self, fleet: Any, i: int, history: list[tuple[float, float, float, float]]):
        """Draw env ``i``; return the frame (rgb_array) or show it (human)."""
        pg = self.pg
        surf = self.surface
        surf.fill(_BG)
        v = float(fleet.v[i])
        target = float(fleet.v_adv[i])
        self._hud(surf, v, target)
        self._strip(surf, fleet, i)
        self._trace(surf, history)
        if self.mode == "human":
            if self.window is None:
                pg.display.init()
                self.window = pg.display.set_mode((WIDTH, HEIGHT))
                self.clock = pg.time.Clock()
            self.window.blit(surf, (0, 0))
            pg.event.pump()
            pg.display.flip()
            self.clock.tick(self.fps)
            return None
        return np.ascontiguousarray(np.transpose(pg.surfarray.array3d(surf), (1, 0, 2)),
                                    dtype=np.uint8)

    def _text(self, surf, text: str, pos, font=None, color=_FG, center=False) -> None:
        img = (font or self.font).render(text, True, color)
        rect = img.get_rect(center=pos) if center else img.get_rect(topleft=pos)
        surf.blit(img, rect)

    def _hud(self, surf, v: float, target: float) -> None:
        pg = self.pg
        cx, cy, r_in, r_out = 150, 190, 80, 110
        pg.draw.circle(surf, (40, 46, 60), (cx, cy), r_out, 0)
        pg.draw.circle(surf, _GREY, (cx, cy), r_out, 2)
        diff = (target - v) * MPH
        frac = max(-1.0, min(1.0, diff / FULL_RING_MPH))
        if abs(frac) > 1e-3:
            color = _GREEN if frac > 0 else _AMBER
            rect = pg.Rect(cx - r_out + 4, cy - r_out + 4, 2 * r_out - 8, 2 * r_out - 8)
            top = math.pi / 2
            start, stop = (top - 2 * math.pi * frac, top) if frac > 0 else \
                (top, top - 2 * math.pi * frac)
            pg.draw.arc(surf, color, rect, start, stop, 14)
        pg.draw.circle(surf, (25, 30, 40), (cx, cy), r_in, 0)
        self._text(surf, f"{v * MPH:.0f}", (cx, cy - 14), self.big, center=True)
        self._text(surf, "mph", (cx, cy + 16), center=True)
        text = hud_text(v, target)
        color = _GREEN if text == "speed up" else (_AMBER if text == "slow down" else _FG)
        self._text(surf, text, (cx, cy + 40), color=color, center=True)
        self._text(surf, f"target {target * MPH:.0f} mph", (cx, cy + r_out + 18), center=True)

    def _strip(self, surf, fleet: Any, i: int) -> None:
        pg = self.pg
        x0, x1, y0, y1 = 310, 630, 20, 170
        pg.draw.rect(surf, (30, 34, 44), (x0, y0, x1 - x0, y1 - y0))
        s = float(fleet.s[i])
        scale = (x1 - x0) / STRIP_AHEAD_M
        grid = s + np.linspace(0.0, STRIP_AHEAD_M, 60)

        def ypos(vv):
            return y1 - 10 - (y1 - y0 - 30) * np.clip(np.asarray(vv) / 25.0, 0, 1)

        lim = np.asarray(self.route.speed_limit_at(np.minimum(grid, self.route.length_m)))
        dp = np.asarray(fleet.profile.speed_at(grid))
        xs = x0 + (grid - s) * scale
        pg.draw.lines(surf, _GREY, False, list(zip(xs, ypos(lim), strict=True)), 2)
        pg.draw.lines(surf, _BLUE, False, list(zip(xs, ypos(dp), strict=True)), 2)
        for pos in self.route.stop_positions_m:
            if s <= pos <= s + STRIP_AHEAD_M:
                x = x0 + (pos - s) * scale
                pg.draw.rect(surf, _RED, (x - 3, y1 - 40, 6, 38))
        t_sig = float(fleet.t[i] + fleet.clock[i])
        for j, pos in enumerate(self.route.light_positions_m):
            if s <= pos <= s + STRIP_AHEAD_M:
                x = x0 + (pos - s) * scale
                phase, _ = self.route.light_phase(j, t_sig)
                pg.draw.circle(surf, _PHASE[int(phase)], (int(x), y0 + 14), 8)
        pg.draw.polygon(surf, _FG, [(x0 + 2, y1 - 2), (x0 + 14, y1 - 8), (x0 + 2, y1 - 14)])
        self._text(surf, f"s = {s:.0f} m   limit (grey), DP (blue)", (x0 + 6, y1 + 4))

    def _trace(self, surf, history) -> None:
        pg = self.pg
        x0, x1, y0, y1 = 310, 630, 200, 390
        pg.draw.rect(surf, (30, 34, 44), (x0, y0, x1 - x0, y1 - y0))
        if len(history) < 2:
            return
        h = np.asarray(history)
        t_end = h[-1, 0]
        keep = h[:, 0] >= t_end - TRACE_S
        h = h[keep]
        if len(h) < 2:
            return
        xs = x1 - (t_end - h[:, 0]) / TRACE_S * (x1 - x0)
        vmax = max(25.0, float(np.max(h[:, 1:])) * 1.05)

        def ypos(vv):
            return y1 - 4 - (y1 - y0 - 24) * np.clip(vv / vmax, 0, 1)

        for col, color in ((3, _GREY), (2, _AMBER), (1, _GREEN)):
            pg.draw.lines(surf, color, False, list(zip(xs, ypos(h[:, col]), strict=True)), 2)
        self._text(surf, "speed (green), advisory (amber), limit (grey)", (x0 + 6, y0 + 4))

    def close(self) -> None:
        """Close the window, if one is open."""
        if self.window is not None:
            self.pg.display.quit()
            self.window = None
