"""highway-env's top-down view of the car, its leader and the next stop line or light.

With ``traffic=True`` the rendered frame (:mod:`koopenv.envs.render`) gains a strip below the
head-up display, drawn by highway-env's own graphics (``RoadGraphics``, ``VehicleGraphics``
on a ``WorldSurface``): the route unrolled as one straight lane, the seated car (green) at a
quarter of the strip's width, its leader when one is there (blue), and the next stop sign
(red line) or traffic light (a line in its phase's colour) when it lies within the strip.
Labels on the strip give the gap and the leader's speed. Positions are the env's fronts;
highway-env places a vehicle by its centre, so each is drawn half a length behind its
front.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from koopenv.envs import traffic
from koopenv.units import MPS_PER_MPH

STRIP_HEIGHT = 120
"""Height of the top-down strip [px] (its width is the frame's)."""
VIEW_M = 160.0
"""Road shown across the strip [m]."""
EGO_AT = 0.25
"""Where the car sits across the strip, as a fraction of its width [-]."""
EGO_COLOR = (50, 200, 0)
LEADER_COLOR = (100, 200, 255)
_PHASE_COLORS = ((50, 200, 0), (230, 200, 0), (235, 60, 60))
_STOP_COLOR = (235, 60, 60)
_TEXT = (235, 235, 235)


class TopDownView:
    """Draws the strip for one env of a :class:`~koopenv.envs.fleet.Fleet`.

    :param route: the route
    :param width: strip width [px]
    :param pygame: the pygame module the frame is drawn with (already initialised)
    """

    def __init__(self, route: Any, width: int, pygame: Any) -> None:
        from highway_env.road.lane import LineType, StraightLane
        from highway_env.road.road import Road, RoadNetwork
        from highway_env.vehicle.kinematics import Vehicle

        self.pg = pygame
        self.width = width
        net = RoadNetwork()
        net.add_lane("start", "end", StraightLane(
            [0.0, 0.0], [route.length_m + VIEW_M, 0.0],
            line_types=(LineType.CONTINUOUS_LINE, LineType.CONTINUOUS_LINE)))
        self.road = Road(network=net, record_history=False)
        self.ego = Vehicle(self.road, [0.0, 0.0])
        self.ego.color = EGO_COLOR
        self.leader = Vehicle(self.road, [0.0, 0.0])
        self.leader.color = LEADER_COLOR
        self.font = pygame.font.Font(None, 18)

    def draw(self, fleet: Any, i: int) -> Any:
        """The strip of env ``i`` as a pygame surface (``width x STRIP_HEIGHT``)."""
        from highway_env.road.graphics import RoadGraphics, WorldSurface

        pg = self.pg
        size = (self.width, STRIP_HEIGHT)
        surface = WorldSurface(size, 0, pg.Surface(size))
        surface.scaling = self.width / VIEW_M
        surface.centering_position = [EGO_AT, 0.5]
        half = self.ego.LENGTH / 2.0
        s = float(fleet.s[i])
        self.ego.position = np.array([s - half, 0.0])
        self.ego.speed = float(fleet.v[i])
        lead = fleet.lead[i]
        present = bool(lead[traffic.L_PRESENT])
        self.road.vehicles = [self.ego]
        if present:
            self.leader.position = np.array([lead[traffic.L_S] - half, 0.0])
            self.leader.speed = float(lead[traffic.L_V])
            self.road.vehicles.append(self.leader)
        surface.move_display_window_to(self.ego.position)
        RoadGraphics.display(self.road, surface)
        self._line(surface, fleet, i, s)
        RoadGraphics.display_traffic(self.road, surface, offscreen=True)
        if present:
            gap = float(lead[traffic.L_GAP])
            text = (f"leader: gap {gap:.0f} m, {lead[traffic.L_V] / MPS_PER_MPH:.0f} mph; "
                    f"headway {lead[traffic.L_HEADWAY]:.1f} s")
        else:
            text = "no leader"
        surface.blit(self.font.render(text, True, _TEXT), (6, 4))
        return surface

    def _line(self, surface: Any, fleet: Any, i: int, s: float) -> None:
        """The next stop sign or light ahead, if within the strip, across the lane."""
        g = fleet.guard
        stop = float(g.stop_pos[g.stop_idx[i]])
        light = float(g.light_pos[g.light_idx[i]])
        if min(stop, light) - s > (1.0 - EGO_AT) * VIEW_M:
            return
        if stop <= light:
            color, label = _STOP_COLOR, "stop"
        else:
            phase, _ = fleet.route.light_phase(int(g.light_idx[i]),
                                               float(fleet.t[i] + fleet.clock[i]))
            color, label = _PHASE_COLORS[int(phase)], "light"
        pos = min(stop, light)
        x, y0 = surface.pos2pix(pos, -2.0)
        _, y1 = surface.pos2pix(pos, 2.0)
        self.pg.draw.line(surface, color, (x, y0), (x, y1), 4)
        surface.blit(self.font.render(label, True, color), (x + 4, y1 + 2))

