"""Rendering of the speed-advisory env: the paper's head-up display, the road ahead, a trace.

One frame (``640 x 400`` uint8 RGB) is drawn with pygame on an off-screen surface
(``SDL_VIDEODRIVER=dummy`` is set when no display is available, so ``rgb_array`` works
headless). Every part is labelled on the frame itself:

* **Header** (top): the seated driver (``info["driver"]``), the elapsed time [s], the position
  along the route [m] and, once the episode is over, whether the car arrived or ran away.
* **Driver display** (left): what the driver sees. The inner circle shows the current speed
  [mph] and the action text, *slow down* / *maintain* / *speed up*, from the sign of
  ``advised - current`` (``maintain`` within 1 mph); the outer ring is an arc proportional to
  ``advised - current`` (clockwise, green, to speed up; counter-clockwise, amber, to slow
  down; full ring at 10 mph). Below it the advised speed and the posted limit [mph], then the
  distance to the next traffic light with its phase and the time until it changes, and the
  distance to the next stop sign.
* **Trip** (bottom left): fuel [g], battery energy [kWh] (net, drawn from the battery) and
  equivalent fuel [g] used so far, the state of charge [%], the last step's reward, the
  episode's cost (the sum of the DP stage costs) and the red-light and stop-sign violations.
* **Road ahead** (top right): the next 500 m against the distance ahead [m]: the speed limit
  and the DP profile [mph], stop signs (red bars), traffic lights in their current phase, the
  route's end, and the car's speed (green dot).
* **Trace** (bottom right): speed, displayed advisory and limit [mph] over the last 120 s of
  elapsed time [s].
* **Top-down view** (below, with ``traffic=True``): highway-env's view of the car, its
  leader and the next stop line or light (:mod:`koopenv.envs.topdown`); the frame is then
  ``640 x 520``.
"""

from __future__ import annotations

import math
import os
from typing import Any, NamedTuple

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
SPEED_AXIS_MPH = 60.0
"""Top of the plots' speed axes [mph]; raised in steps of :data:`SPEED_TICK_MPH` when a speed
shown is higher."""
SPEED_TICK_MPH = 20.0
"""Spacing of the speed axes' ticks [mph]."""
DISTANCE_TICK_M = 100.0
"""Spacing of the road-ahead plot's distance ticks [m]."""
TIME_TICK_S = 20.0
"""Spacing of the trace's time ticks [s]."""

_BG = (18, 22, 30)
_PANEL = (30, 34, 44)
_GRID = (48, 54, 68)
_FG = (230, 230, 230)
_DIM = (150, 155, 165)
_GREEN = (60, 200, 90)
_AMBER = (240, 170, 40)
_RED = (220, 50, 50)
_BLUE = (80, 160, 240)
_GREY = (110, 110, 120)
_WHITE = (245, 245, 245)
_BLACK = (10, 10, 10)
_PHASE = (_GREEN, _AMBER, _RED)
_PHASE_NAME = ("green", "yellow", "red")

# layout [px]: plot areas (x0, y0, x1, y1) of the right column, the HUD circle
_STRIP = (298, 44, 624, 164)
_TRACE = (298, 222, 624, 358)
_HUD_C, _HUD_R_OUT, _HUD_R_IN = (125, 122), 86, 62
_TRIP_LABELS = (("fuel", "battery", "SoC"), ("equiv. fuel", "step reward", "episode cost"))
_TRIP_X = (10, 88, 166)


HISTORY_MAX = 600
"""Decision periods of speed history kept for the HUD's trace (the oldest 100 are dropped
when it is full)."""


class HistoryRow(NamedTuple):
    """One decision period of the HUD's history (a tuple; the first four fields are the
    trace's ``(t, v, displayed advisory, limit)``)."""

    t: float
    """Elapsed time [s]."""
    v: float
    """Speed [m/s]."""
    v_adv: float
    """Displayed advisory [m/s]."""
    limit: float
    """Posted speed limit [m/s]."""
    s: float
    """Position [m]."""
    reward: float
    """Reward of the step that ended here (0 at a reset)."""
    cost: float
    """Episode cost so far (sum of the stage costs)."""
    n_red: int
    """Red lights run so far."""
    n_stop: int
    """Stop signs run so far."""
    speeding_m: float
    """Speeding integral so far [m]."""


def record_history(history: list[tuple[float, ...]], fleet: Any, i: int = 0,
                   reward: float = 0.0) -> None:
    """Append env ``i``'s state as a :class:`HistoryRow` to the HUD's history.

    A row earlier in time than the last one (a new episode, e.g. a vector env's autoreset)
    starts the history anew.

    :param history: the env's history list (bounded to :data:`HISTORY_MAX` entries)
    :param fleet: the env's :class:`koopenv.envs.fleet.Fleet`
    :param i: which env of the fleet
    :param reward: the reward of the step that ended here (0 at a reset)
    """
    t, s = float(fleet.t[i]), float(fleet.s[i])
    cost, speeding = float(fleet.cost[i]), float(fleet.speeding_s[i])
    n_red, n_stop = int(fleet.n_red[i]), int(fleet.n_stop[i])
    if history and t < history[-1][0]:
        history.clear()
    lim = fleet.limit_at(min(s, fleet.length))
    history.append(HistoryRow(t, float(fleet.v[i]), float(fleet.v_adv[i]), lim, s, float(reward),
                              cost, n_red, n_stop, speeding))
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


def _speed_axis(top_mph: float) -> float:
    """Top of a speed axis showing speeds up to ``top_mph`` [mph]."""
    if math.isfinite(top_mph) and top_mph > SPEED_AXIS_MPH:
        return SPEED_TICK_MPH * math.ceil(top_mph / SPEED_TICK_MPH)
    return SPEED_AXIS_MPH


def _num(x: float, digits: int) -> str:
    """``x`` with ``digits`` decimals, without a negative zero."""
    text = f"{x:.{digits}f}"
    return text[1:] if text.startswith("-") and not any(c in "123456789" for c in text) \
        else text


class HudRenderer:
    """Draws frames of one env of a :class:`~koopenv.envs.fleet.Fleet`.

    :param route: the route
    :param render_mode: ``"rgb_array"`` or ``"human"``
    :param fps: frame rate of the human window
    """

    def __init__(self, route: Any, render_mode: str, fps: int = 10,
                 traffic: bool = False) -> None:
        if render_mode != "human" and "DISPLAY" not in os.environ:
            os.environ.setdefault("SDL_VIDEODRIVER", "dummy")
        os.environ.setdefault("PYGAME_HIDE_SUPPORT_PROMPT", "1")
        import pygame

        self.pg = pygame
        pygame.font.init()
        self.route = route
        self.mode = render_mode
        self.fps = fps
        self.topdown = None
        """highway-env's top-down strip below the display, with traffic
        (:class:`koopenv.envs.topdown.TopDownView`)."""
        self.height = HEIGHT
        """Frame height [px]: :data:`HEIGHT`, plus the top-down strip with traffic."""
        if traffic:
            from koopenv.envs.topdown import STRIP_HEIGHT, TopDownView

            self.topdown = TopDownView(route, WIDTH, pygame)
            self.height = HEIGHT + STRIP_HEIGHT
        self.surface = pygame.Surface((WIDTH, self.height))
        self.small = pygame.font.Font(None, 16)
        self.font = pygame.font.Font(None, 18)
        self.mid = pygame.font.Font(None, 28)
        self.big = pygame.font.Font(None, 54)
        self.window = None
        self.clock = None
        self._cache: dict[tuple, Any] = {}
        self.text_rects: list[tuple[str, Any]] = []
        """``(text, pygame.Rect)`` of every text on the last frame."""
        self._background, self._static_rects = self._draw_background()

    # ------------------------------------------------------------------------------ frame
    def draw(self, fleet: Any, i: int, history: list[tuple[float, ...]]):
        """Draw env ``i``; return the frame (rgb_array) or show it (human)."""
        pg = self.pg
        surf = self.surface
        surf.blit(self._background, (0, 0))
        self.text_rects = list(self._static_rects)
        info = fleet.info(i)
        self._header(surf, fleet, i, info)
        self._hud(surf, info["speed_mps"], info["advisory_mps"])
        self._signs(surf, fleet, i, info)
        self._trip(surf, info, history)
        self._strip(surf, fleet, i)
        self._trace(surf, history)
        if self.topdown is not None:
            surf.blit(self.topdown.draw(fleet, i), (0, HEIGHT))
        if self.mode == "human":
            if self.window is None:
                pg.display.init()
                self.window = pg.display.set_mode((WIDTH, self.height))
                self.clock = pg.time.Clock()
            self.window.blit(surf, (0, 0))
            pg.event.pump()
            pg.display.flip()
            self.clock.tick(self.fps)
            return None
        buf = pg.image.tobytes(surf, "RGB")
        return np.frombuffer(buf, dtype=np.uint8).reshape(self.height, WIDTH, 3).copy()

    # ------------------------------------------------------------------------------ text
    def _render(self, text: str, font, color):
        key = (text, id(font), color)
        img = self._cache.get(key)
        if img is None:
            if len(self._cache) > 2048:
                self._cache.clear()
            img = font.render(text, True, color)
            self._cache[key] = img
        return img

    def _text(self, surf, text: str, pos, font=None, color=_FG, anchor: str = "topleft",
              max_w: int | None = None, rects: list | None = None):
        """Blit ``text`` with its ``anchor`` (a pygame.Rect attribute) at ``pos``, shortened
        with "..." to ``max_w`` px; return its rect."""
        font = font or self.font
        if max_w is not None and font.size(text)[0] > max_w:
            while text and font.size(text + "...")[0] > max_w:
                text = text[:-1]
            text += "..."
        img = self._render(text, font, color)
        rect = img.get_rect(**{anchor: pos})
        surf.blit(img, rect)
        (self.text_rects if rects is None else rects).append((text, rect))
        return rect

    # ------------------------------------------------------------------------------ static
    def _draw_background(self):
        """The parts of the frame that never change: panels, legends, axis titles."""
        pg = self.pg
        bg = pg.Surface((WIDTH, HEIGHT))
        bg.fill(_BG)
        rects: list = []
        pg.draw.rect(bg, _PANEL, (0, 0, WIDTH, 20))
        pg.draw.circle(bg, (40, 46, 60), _HUD_C, _HUD_R_OUT, 0)
        pg.draw.circle(bg, _GREY, _HUD_C, _HUD_R_OUT, 2)
        pg.draw.rect(bg, (40, 46, 60), (8, 214, 114, 46), border_radius=4)
        pg.draw.rect(bg, _WHITE, (128, 214, 114, 46), border_radius=4)
        pg.draw.rect(bg, _BLACK, (131, 217, 108, 40), 2, border_radius=3)
        self._text(bg, "ADVISED", (65, 217), self.small, _DIM, "midtop", rects=rects)
        self._text(bg, "SPEED LIMIT", (185, 219), self.small, _BLACK, "midtop", rects=rects)
        pg.draw.rect(bg, _PANEL, (4, 306, 242, 90), border_radius=4)
        for row, labels in enumerate(_TRIP_LABELS):
            for col, label in enumerate(labels):
                self._text(bg, label, (_TRIP_X[col], 309 + 32 * row), self.small, _DIM,
                           rects=rects)
        self._text(bg, "violations", (10, 378), self.small, _DIM, rects=rects)
        for box in (_STRIP, _TRACE):
            x0, y0, x1, y1 = box
            pg.draw.rect(bg, _PANEL, (x0, y0, x1 - x0, y1 - y0))
            label = self._render("speed [mph]", self.small, _DIM)
            img = pg.transform.rotate(label, 90)
            rect = img.get_rect(center=(268, (y0 + y1) // 2))
            bg.blit(img, rect)
            rects.append(("speed [mph]", rect))
        # road ahead: legend, distance axis
        x0, y0, x1, y1 = _STRIP
        x = self._text(bg, "road ahead", (262, 23), self.font, rects=rects).right + 12
        x = self._legend_line(bg, x, 29, _GREY, "limit", rects)
        x = self._legend_line(bg, x, 29, _BLUE, "DP profile", rects)
        pg.draw.rect(bg, _RED, (x, 23, 4, 12))
        x = self._text(bg, "stop sign", (x + 8, 24), self.small, rects=rects).right + 10
        pg.draw.circle(bg, _GREEN, (x + 4, 29), 5)
        self._text(bg, "light", (x + 12, 24), self.small, rects=rects)
        scale = (x1 - x0) / STRIP_AHEAD_M
        for d in np.arange(0.0, STRIP_AHEAD_M + 1e-9, DISTANCE_TICK_M):
            xt = round(x0 + d * scale)
            pg.draw.line(bg, _GRID, (xt, y0), (xt, y1))
            pg.draw.line(bg, _DIM, (xt, y1), (xt, y1 + 4))
            self._text(bg, f"{d:.0f}", (xt, y1 + 6), self.small, _DIM, "midtop", rects=rects)
        self._text(bg, "distance ahead [m]", (x1, y1 + 19), self.small, _DIM, "topright",
                   rects=rects)
        # trace: legend, time axis title
        x0, y0, x1, y1 = _TRACE
        x = self._text(bg, f"last {TRACE_S:.0f} s", (262, 201), self.font, rects=rects).right
        x += 12
        x = self._legend_line(bg, x, 207, _GREEN, "speed", rects)
        x = self._legend_line(bg, x, 207, _AMBER, "advised", rects)
        self._legend_line(bg, x, 207, _GREY, "limit", rects)
        self._text(bg, "elapsed time [s]", (x1, y1 + 19), self.small, _DIM, "topright",
                   rects=rects)
        return bg, rects

    def _legend_line(self, surf, x: int, y: int, color, label: str, rects: list) -> int:
        self.pg.draw.line(surf, color, (x, y), (x + 14, y), 3)
        return self._text(surf, label, (x + 18, y - 5), self.small, rects=rects).right + 10

    # ------------------------------------------------------------------------------ parts
    def _header(self, surf, fleet: Any, i: int, info: dict) -> None:
        self._text(surf, f"driver {info['driver']}", (6, 4), max_w=200)
        self._text(surf, f"time {info['elapsed_s']:.1f} s", (214, 4), max_w=100)
        self._text(surf, f"position {info['position_m']:.0f} / {fleet.length:.0f} m",
                   (320, 4), max_w=190)
        if info["runaway"]:
            self._text(surf, "runaway: truncated", (WIDTH - 6, 4), color=_RED,
                       anchor="topright")
        elif bool(fleet.arrived[i]):
            self._text(surf, "arrived", (WIDTH - 6, 4), color=_GREEN, anchor="topright")

    def _hud(self, surf, v: float, target: float) -> None:
        pg = self.pg
        (cx, cy), r_out, r_in = _HUD_C, _HUD_R_OUT, _HUD_R_IN
        diff = (target - v) * MPH
        frac = max(-1.0, min(1.0, diff / FULL_RING_MPH)) if diff == diff else 0.0
        if abs(frac) > 1e-3:
            color = _GREEN if frac > 0 else _AMBER
            rect = pg.Rect(cx - r_out + 4, cy - r_out + 4, 2 * r_out - 8, 2 * r_out - 8)
            top = math.pi / 2
            start, stop = (top - 2 * math.pi * frac, top) if frac > 0 else \
                (top, top - 2 * math.pi * frac)
            pg.draw.arc(surf, color, rect, start, stop, 14)
        pg.draw.circle(surf, (25, 30, 40), (cx, cy), r_in, 0)
        self._text(surf, f"{v * MPH:.0f}", (cx, cy - 16), self.big, anchor="center",
                   max_w=2 * r_in - 16)
        self._text(surf, "mph", (cx, cy + 10), self.font, _DIM, "midtop")
        text = hud_text(v, target)
        color = _GREEN if text == "speed up" else (_AMBER if text == "slow down" else _FG)
        self._text(surf, text, (cx, cy + 28), self.font, color, "midtop")

    def _signs(self, surf, fleet: Any, i: int, info: dict) -> None:
        """Advised speed, posted limit, next light and stop sign."""
        pg = self.pg
        s = info["position_m"]
        self._text(surf, f"{info['advisory_mps'] * MPH:.0f} mph", (65, 246), self.mid,
                   _AMBER, "center", max_w=108)
        lim = fleet.limit_at(min(s, fleet.length)) * MPH
        self._text(surf, f"{lim:.0f}", (185, 246), self.mid, _BLACK, "center", max_w=100)
        g = fleet.guard
        li, si = int(g.light_idx[i]), int(g.stop_idx[i])
        d_light, d_stop = float(g.light_pos[li]) - s, float(g.stop_pos[si]) - s
        if math.isfinite(d_light):
            phase, ttc = self.route.light_phase(li, float(fleet.t[i] + fleet.clock[i]))
            phase = int(phase)
            pg.draw.circle(surf, _PHASE[phase], (14, 274), 6)
            text = f"light in {max(d_light, 0.0):.0f} m: {_PHASE_NAME[phase]} for " \
                   f"{float(ttc):.0f} s"
        else:
            text = "no more traffic lights"
        self._text(surf, text, (26, 268), max_w=220)
        if math.isfinite(d_stop):
            pg.draw.rect(surf, _RED, (11, 288, 7, 12))
            text = f"stop sign in {max(d_stop, 0.0):.0f} m"
        else:
            text = "no more stop signs"
        self._text(surf, text, (26, 288), max_w=220)

    def _trip(self, surf, info: dict, history) -> None:
        reward = history[-1][5] if history and len(history[-1]) > 5 else 0.0
        values = ((f"{info['fuel_g']:.1f} g", f"{_num(info['battery_kwh'], 3)} kWh",
                   f"{100.0 * info['soc']:.1f} %"),
                  (f"{info['eqf_g']:.1f} g", _num(reward, 3), _num(info["cost"], 2)))
        for row, texts in enumerate(values):
            for col, text in enumerate(texts):
                self._text(surf, text, (_TRIP_X[col], 321 + 32 * row), max_w=74)
        viol = info["violations"]
        for x, name, n in ((74, "red light", viol["red_light"]),
                           (162, "stop sign", viol["stop_sign"])):
            self._text(surf, f"{name} {n}", (x, 377), color=_RED if n else _FG, max_w=82)

    def _y_axis(self, surf, box, top: float) -> None:
        """Speed ticks of a plot whose axis runs 0..``top`` [mph]."""
        pg = self.pg
        x0, y0, x1, y1 = box
        step = SPEED_TICK_MPH * max(1, round(top / SPEED_AXIS_MPH))
        for k in range(int(top // step) + 1):
            y = round(y1 - (y1 - y0) * k * step / top)
            if k:
                pg.draw.line(surf, _GRID, (x0, y), (x1, y))
            self._text(surf, f"{k * step:.0f}", (x0 - 7, y), self.small, _DIM, "midright")

    def _strip(self, surf, fleet: Any, i: int) -> None:
        pg = self.pg
        x0, y0, x1, y1 = _STRIP
        s = float(fleet.s[i])
        scale = (x1 - x0) / STRIP_AHEAD_M
        grid = s + np.linspace(0.0, STRIP_AHEAD_M, 60)
        lim = np.asarray(self.route.speed_limit_at(np.minimum(grid, self.route.length_m))) * MPH
        dp = np.asarray(fleet.profile.speed_at(grid)) * MPH
        v = float(fleet.v[i]) * MPH
        top = _speed_axis(max(float(np.max(lim)), float(np.max(dp)), v))
        self._y_axis(surf, _STRIP, top)

        def ypos(vv):
            return y1 - (y1 - y0) * np.clip(np.nan_to_num(np.asarray(vv) / top), 0.0, 1.0)

        xs = x0 + (grid - s) * scale
        surf.set_clip(pg.Rect(x0, y0, x1 - x0 + 1, y1 - y0 + 1))
        end = self.route.length_m
        if s <= end <= s + STRIP_AHEAD_M:
            xe = round(x0 + (end - s) * scale)
            for y in range(y0, y1, 8):
                pg.draw.line(surf, _WHITE, (xe, y), (xe, y + 4), 2)
        pg.draw.lines(surf, _GREY, False, list(zip(xs, ypos(lim), strict=True)), 4)
        pg.draw.lines(surf, _BLUE, False, list(zip(xs, ypos(dp), strict=True)), 2)
        for pos in self.route.stop_positions_m:
            if s <= pos <= s + STRIP_AHEAD_M:
                x = x0 + (pos - s) * scale
                pg.draw.rect(surf, _RED, (x - 3, y1 - 36, 6, 36))
        ahead = [j for j, pos in enumerate(self.route.light_positions_m)
                 if s <= pos <= s + STRIP_AHEAD_M]
        if ahead:
            phases, _ = self.route.light_phase(np.array(ahead), float(fleet.t[i]
                                                                       + fleet.clock[i]))
            for j, phase in zip(ahead, np.atleast_1d(phases), strict=True):
                x = x0 + (self.route.light_positions_m[j] - s) * scale
                pg.draw.circle(surf, _PHASE[int(phase)], (round(x), y0 + 10), 7)
        surf.set_clip(None)
        pg.draw.circle(surf, _GREEN, (x0, round(float(ypos(v)))), 5)

    def _trace(self, surf, history) -> None:
        pg = self.pg
        x0, y0, x1, y1 = _TRACE
        t_end = float(history[-1][0]) if history else 0.0
        t_start = max(0.0, t_end - TRACE_S)
        # the rows of the window: history is in time order, search from the end
        k = len(history)
        while k > 0 and history[k - 1][0] >= t_start:
            k -= 1
        h = np.array([row[:4] for row in history[k:]], dtype=float).reshape(-1, 4) * \
            np.array([1.0, MPH, MPH, MPH])
        top = _speed_axis(float(np.max(h[:, 1:])) if len(h) else 0.0)
        self._y_axis(surf, _TRACE, top)
        scale = (x1 - x0) / TRACE_S
        tick = TIME_TICK_S * math.ceil(t_start / TIME_TICK_S)
        while tick <= t_start + TRACE_S + 1e-9:
            xt = round(x0 + (tick - t_start) * scale)
            pg.draw.line(surf, _GRID, (xt, y0), (xt, y1))
            pg.draw.line(surf, _DIM, (xt, y1), (xt, y1 + 4))
            self._text(surf, f"{tick:.0f}", (xt, y1 + 6), self.small, _DIM, "midtop")
            tick += TIME_TICK_S
        if len(h) < 2:
            return
        xs = x0 + (h[:, 0] - t_start) * scale
        ys = y1 - (y1 - y0) * np.clip(np.nan_to_num(h[:, 1:] / top), 0.0, 1.0)
        for col, color in ((2, _GREY), (1, _AMBER), (0, _GREEN)):
            pg.draw.lines(surf, color, False, list(zip(xs, ys[:, col], strict=True)), 2)

    def close(self) -> None:
        """Close the window, if one is open."""
        if self.window is not None:
            self.pg.display.quit()
            self.window = None
