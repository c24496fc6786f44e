"""Traffic: the compiled leader against highway-env, the gap guard, the plan, the env with
``traffic=True`` (determinism, single = vector, no collisions, observation and info)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from koopenv.envs import SpeedAdvisoryEnv, SpeedAdvisoryVectorEnv, sample, traffic
from koopenv.envs.config import EnvConfig
from koopenv.envs.seats import GuardParams

DT = 0.025


def _straight_road(length_m: float = 3000.0, limit_mps: float = 15.0, stop_m=(),
                   light=None) -> sample.Road:
    """A flat road with the given stop signs and at most one light ``(pos, cycle, green,
    yellow, offset)``."""
    n = int(length_m) + 3
    lights = [light] if light else []
    return sample.make_road(
        grade=np.zeros(n), slope=np.zeros(n), limits=np.full(n, limit_mps),
        stop_pos=np.array([*stop_m, np.inf]),
        light_pos=np.array([x[0] for x in lights] + [np.inf]),
        cycle=np.array([x[1] for x in lights] + [1.0]),
        green=np.array([x[2] for x in lights] + [1.0]),
        yellow=np.array([x[3] for x in lights] + [0.0]),
        offset=np.array([x[4] for x in lights] + [0.0]), length_m=length_m, finish_zone_m=5.0,
        tolerance_mps=0.5, guard=GuardParams(), equivalence_factor=2.5)


def _one_leader(enter_at=0.0, gap=20.0, stay=1e6, ratio=1.0) -> np.ndarray:
    plan = np.zeros((1, len(traffic.PLAN_FIELDS)))
    plan[0, [traffic.P_ENTER, traffic.P_GAP, traffic.P_STAY, traffic.P_RATIO]] = (
        enter_at, gap, stay, ratio)
    return plan


def _drive_leader(road, plan, seconds, s_car=0.0, t0=0.0):
    """The leader alone, in periods of 1 s (the car stands at ``s_car``): its positions and
    speeds after each sample."""
    lead = traffic.empty_lead(1)[0]
    track = np.empty((len(sample.TRACK_FIELDS), 41))
    out = []
    for p in range(int(round(seconds))):
        sample.leader_period(road, lead, plan, s_car, 0.0, 0, 0, t0 + p * 1.0, track)
        s_l, v_l = track[sample.TR_LEAD_S, 1:], track[sample.TR_LEAD_V, 1:]
        out += list(zip(s_l, v_l, np.isfinite(s_l), strict=True))
    return np.array(out), lead


# ------------------------------------------------------------------ the leader vs highway-env
def test_a_free_leader_drives_as_highway_env_integrates_its_idm_vehicle():
    hw_road = pytest.importorskip("highway_env.road.road")
    hw_lane = pytest.importorskip("highway_env.road.lane")
    hw_behavior = pytest.importorskip("highway_env.vehicle.behavior")
    net = hw_road.RoadNetwork()
    net.add_lane("a", "b", hw_lane.StraightLane([0.0, 0.0], [5000.0, 0.0],
                                                 speed_limit=100.0))
    road = hw_road.Road(network=net)
    start = 25.0  # the leader pulls in at the car's 0 m with a 20 m gap: its front at 25 m
    vehicle = hw_behavior.IDMVehicle(road, [start, 0.0], heading=0.0, speed=0.0,
                                     target_speed=12.0)
    road.vehicles.append(vehicle)
    ours, _ = _drive_leader(_straight_road(limit_mps=15.0), _one_leader(ratio=0.8), 20.0)
    ref = []
    for _ in range(len(ours)):
        vehicle.act()
        vehicle.step(DT)
        ref.append((vehicle.position[0], vehicle.speed))
    ref = np.array(ref)
    # the leader pulls in at the first period's start at rest (the car's speed), then drives
    np.testing.assert_allclose(ours[:, 0], ref[:, 0], atol=1e-6)
    np.testing.assert_allclose(ours[:, 1], ref[:, 1], atol=1e-9)
    assert ours[-1, 1] == pytest.approx(12.0, abs=0.2)


def test_a_leader_stops_at_a_stop_sign_dwells_and_goes_on():
    line = 200.0
    path, lead = _drive_leader(_straight_road(stop_m=(line,)), _one_leader(), 60.0)
    s, v = path[:, 0], path[:, 1]
    stopped = np.flatnonzero(v < traffic.LEADER_AT_REST_MPS)
    stopped = stopped[stopped > 10]
    assert stopped.size  # it came to rest ...
    s_rest = s[stopped[0]]
    assert line - traffic.LEADER_SERVED_M < s_rest <= line  # ... at the line, not over it
    rest_s = np.sum((v < traffic.LEADER_AT_REST_MPS) & (np.abs(s - s_rest) < 0.05)) * DT
    assert rest_s >= traffic.LEADER_DWELL_S - DT
    assert s[-1] > line + 100.0 and lead[traffic.L_SI] == 1  # served and gone on


def test_a_leader_waits_at_a_red_light_and_goes_at_green():
    light = (300.0, 60.0, 30.0, 4.0, 0.0)  # green 0-30 s, yellow to 34, red to 60
    path, _ = _drive_leader(_straight_road(light=light), _one_leader(), 90.0, t0=20.0)
    s, v = path[:, 0], path[:, 1]
    t = 20.0 + DT * np.arange(1, len(s) + 1)
    red = ((t % 60.0) >= 34.0)
    assert not np.any((s > light[0]) & red & (np.roll(s, 1) <= light[0]))  # never crosses at red
    waiting = (v < 0.1) & (s > 250.0) & (s <= light[0])
    assert waiting.any() and s[-1] > light[0]


def test_a_leader_turns_off_where_planned_and_the_next_one_pulls_in():
    plan = np.vstack([_one_leader(0.0, 20.0, 150.0), _one_leader(100.0, 30.0, 1e6)])
    road = _straight_road()
    lead = traffic.empty_lead(1)[0]
    track = np.empty((len(sample.TRACK_FIELDS), 41))
    for p in range(30):  # 30 periods of 1 s, the car standing at 0 m
        sample.leader_period(road, lead, plan, 0.0, 0.0, 0, 0, p * 1.0, track)
    assert lead[traffic.L_PRESENT] == 0 and lead[traffic.L_NEXT] == 1  # gone, car at 0 m
    assert np.all(track[sample.TR_LEAD_S] == np.inf)  # no leader on the track: no gap cap
    sample.leader_enter(road, lead, plan, 99.0, 5.0, 0, 0)
    assert lead[traffic.L_PRESENT] == 0  # the car is short of the entry point
    sample.leader_period(road, lead, plan, 100.0, 5.0, 0, 0, 30.0, track)
    assert lead[traffic.L_PRESENT] == 1 and lead[traffic.L_NEXT] == 1
    entry = 100.0 + 30.0 + lead[traffic.L_HEADWAY] * 5.0 + traffic.LEADER_LENGTH_M
    assert track[sample.TR_LEAD_S, 0] == entry  # pulled in at the period's start
    assert track[sample.TR_LEAD_V, 0] == 5.0
    assert track[sample.TR_LEAD_S, 1] == pytest.approx(entry + 5.0 * DT)  # one sample on


def test_a_chunk_of_leaders_drives_each_as_if_alone():
    """Leaders drive their samples together (sample.leader_chunk); each must come out as the
    one-car call gives it, chunk edges and cars not started included."""
    road = _straight_road(length_m=3000.0, stop_m=(400.0, 1500.0),
                          light=(900.0, 50.0, 25.0, 4.0, 7.0))
    n, k = 37, 40  # two full chunks of 16 and a short one
    rng = np.random.default_rng(0)
    plan = np.stack([traffic.draw_plan(rng, 3000.0) for _ in range(n)])
    lead = traffic.empty_lead(n)
    s_car = rng.uniform(0.0, 1200.0, n)
    v_car = rng.uniform(0.0, 12.0, n)
    si = np.searchsorted(road.stop_pos, s_car, side="right")
    li = np.searchsorted(road.light_pos, s_car, side="right")
    alone = lead.copy()
    track = np.zeros((n, len(sample.TRACK_FIELDS), k + 1))
    track_alone = np.zeros_like(track)
    for p in range(60):
        started = rng.random(n) < 0.9
        t = np.full(n, float(p))
        sample.leader_periods(tuple(road), started, lead, plan, s_car, v_car, t, np.zeros(n),
                              si, li, track)
        for i in np.flatnonzero(started):
            sample.leader_period(road, alone[i], plan[i], s_car[i], v_car[i], si[i], li[i],
                                 float(p), track_alone[i])
        np.testing.assert_array_equal(lead, alone)
        np.testing.assert_array_equal(track[started], track_alone[started])
        s_car = s_car + v_car  # the cars move on, so leaders keep pulling in
    assert lead[:, traffic.L_NEXT].max() >= 1  # some leader turned off in the run


# ------------------------------------------------------------------------- the gap guard
@pytest.mark.parametrize("guarded", [True, False])
def test_the_gap_guard_stops_a_full_throttle_car_behind_a_stopped_leader(guarded):
    road = _straight_road(length_m=5000.0, limit_mps=30.0)
    s_l = 400.0  # a stopped leader's front
    s, v, t = 0.0, 20.0, 0.0
    gaps = []
    guard_c = sample.gap_guard_constants(road.c)
    for _ in range(int(60.0 / DT)):
        cap = sample.gap_guard_accel(guard_c, s_l, 0.0, traffic.DEFAULT_HEADWAY_S, s, v)
        s, v, f, *_ = sample.car_sample(road, 1e5, s, v, t, 0.0, 0, 0, 0.0, 0, guarded, 0.0,
                                        cap)
        t += DT
        gaps.append(s_l - traffic.LEADER_LENGTH_M - s)
    assert min(gaps) > 0.0
    assert v < 0.5 and gaps[-1] < traffic.JAM_GAP_M + 1.0  # it closes up to the jam gap


def test_the_gap_guard_keeps_the_headway_behind_a_steady_leader():
    road = _straight_road(length_m=20000.0, limit_mps=30.0)
    s_l = 60.0
    s, v = 0.0, 15.0
    guard_c = sample.gap_guard_constants(road.c)
    for _ in range(int(120.0 / DT)):
        cap = sample.gap_guard_accel(guard_c, s_l, 15.0, 1.5, s, v)
        s, v, *_ = sample.car_sample(road, 1e5, s, v, 0.0, 0.0, 0, 0, 0.0, 0, True, 0.0, cap)
        s_l += 15.0 * DT
    gap = s_l - traffic.LEADER_LENGTH_M - s
    # IDM's equilibrium behind a steady leader: the bumper gap s0 + T v
    assert v == pytest.approx(15.0, abs=0.05)
    assert gap == pytest.approx(traffic.JAM_GAP_M + 1.5 * 15.0, rel=0.02)


# ---------------------------------------------------------------------------- plan, config
def test_the_plan_is_drawn_from_its_seed_in_range():
    a = traffic.draw_plan(np.random.default_rng(4), 7400.0)
    b = traffic.draw_plan(np.random.default_rng(4), 7400.0)
    np.testing.assert_array_equal(a, b)
    assert a.shape == (traffic.plan_rows(7400.0), len(traffic.PLAN_FIELDS))
    assert np.all(np.diff(a[:, traffic.P_ENTER]) >= traffic.STAY_M[0] + traffic.FREE_M[0])
    lo, hi = traffic.WANTED_RATIO
    assert np.all((a[:, traffic.P_RATIO] >= lo) & (a[:, traffic.P_RATIO] <= hi))


def test_a_person_and_their_surrogate_share_a_headway_in_range():
    h = traffic.person_headway_s("human:17", 0)
    assert h == traffic.person_headway_s("koopman:17", 0)
    assert traffic.HEADWAY_RANGE_S[0] <= h <= traffic.HEADWAY_RANGE_S[1]
    assert h != traffic.person_headway_s("human:18", 0)
    assert traffic.person_headway_s("idm", 0) == traffic.DEFAULT_HEADWAY_S


def test_traffic_must_be_a_bool():
    with pytest.raises(TypeError, match="traffic"):
        EnvConfig.from_kwargs(traffic="yes")


# ---------------------------------------------------------------------------------- the env
def _rollout(env, seed, actions):
    obs, info = env.reset(seed=seed)
    out = [obs]
    for a in actions:
        obs, r, term, trunc, info = env.step(np.array([a], dtype=np.float32))
        out.append(obs)
        if term or trunc:
            break
    return np.array(out), info


def test_traffic_off_keeps_the_observation_and_info():
    env = SpeedAdvisoryEnv(driver="idm")
    obs, info = env.reset(seed=0)
    assert obs.shape == (20,) and "traffic" not in info


@pytest.mark.parametrize("driver", ["koopman:17", "human:18"])
def test_traffic_episodes_are_deterministic_and_the_observation_in_bounds(driver):
    actions = np.random.default_rng(2).uniform(-1, 1, 400)
    runs = [_rollout(SpeedAdvisoryEnv(driver=driver, traffic=True), 11, actions)
            for _ in range(2)]
    np.testing.assert_array_equal(runs[0][0], runs[1][0])
    obs, info = runs[0]
    space = SpeedAdvisoryEnv(driver=driver, traffic=True).observation_space
    assert obs.shape[1] == 22 and all(space.contains(o) for o in obs)
    assert np.isfinite(obs).all()
    tr = info["traffic"]
    assert tr["collisions"] == 0 and tr["following_s"] > 0 and tr["min_gap_m"] > 0
    assert set(tr) == {"leader", "gap_m", "leader_speed_mps", "headway_s", "collisions",
                       "min_gap_m", "following_s", "mean_gap_m"}


@pytest.mark.parametrize("driver", ["koopman:population", "human:17", "idm"])
def test_the_vector_env_with_traffic_equals_single_envs(driver):
    n, seed = 3, 40
    actions = np.random.default_rng(1).uniform(-1, 1, (150, n)).astype(np.float32)
    vec = SpeedAdvisoryVectorEnv(num_envs=n, driver=driver, traffic=True)
    vobs, _ = vec.reset(seed=seed)
    vrows = [vobs]
    for a in actions:
        vobs, *_ = vec.step(a[:, None])
        vrows.append(vobs)
    for i in range(n):
        single, _ = _rollout(SpeedAdvisoryEnv(driver=driver, traffic=True), seed + i,
                             actions[:, i])
        np.testing.assert_array_equal(single, np.array(vrows)[:len(single), i])


def test_no_collision_or_nan_in_random_advice_episodes_of_many_drivers():
    """256 episodes of the study's surrogates (the population draw) under random advice;
    ``scripts/traffic.py`` runs the 1,000-episode check per seat kind."""
    n = 256
    vec = SpeedAdvisoryVectorEnv(num_envs=n, driver="koopman:population", traffic=True)
    obs, _ = vec.reset(seed=500)
    rng = np.random.default_rng(0)
    done = np.zeros(n, dtype=bool)
    followed = 0.0
    while not done.all():
        obs, _, term, trunc, _ = vec.step(rng.uniform(-1, 1, (n, 1)).astype(np.float32))
        assert np.isfinite(obs).all()
        for i in np.flatnonzero((term | trunc) & ~done):
            tr = vec.fleet.traffic_info(i)
            assert tr["collisions"] == 0, (i, tr)
            followed += tr["following_s"]
        done |= term | trunc
    assert followed > 0
    assert math.isfinite(vec.fleet.lead[:, traffic.L_MIN_GAP].min())


# ------------------------------------------------------------------------------ rendering
def test_the_frame_gains_highway_envs_top_down_view_of_car_leader_and_line():
    pytest.importorskip("highway_env")
    from koopenv.envs.render import HEIGHT, WIDTH
    from koopenv.envs.topdown import EGO_COLOR, LEADER_COLOR, STRIP_HEIGHT

    env = SpeedAdvisoryEnv(driver="idm", traffic=True, render_mode="rgb_array")
    env.reset(seed=0)
    fleet = env.fleet
    while not fleet.lead[0, traffic.L_PRESENT] or fleet.lead[0, traffic.L_GAP] > 60.0:
        env.step(np.zeros(1, dtype=np.float32))
    frame = env.render()
    assert frame.shape == (HEIGHT + STRIP_HEIGHT, WIDTH, 3)
    strip = frame[HEIGHT:]
    for color in (EGO_COLOR, LEADER_COLOR):  # both cars drawn in their colours
        assert np.all(strip == np.array(color, dtype=np.uint8), axis=2).any()
    free = SpeedAdvisoryEnv(driver="idm", render_mode="rgb_array")
    free.reset(seed=0)
    assert free.render().shape == (HEIGHT, WIDTH, 3)



# ---------------------------------------------------------------------- collisions, reward
def _cut_in(env, gap_m):
    """A stopped leader put ``gap_m`` ahead of the car's front (bumper to bumper)."""
    fleet = env.fleet
    lead = fleet.lead[0]
    lead[[traffic.L_PRESENT, traffic.L_V, traffic.L_DWELL]] = 1.0, 0.0, 0.0
    lead[traffic.L_S] = fleet.s[0] + traffic.LEADER_LENGTH_M + gap_m
    lead[traffic.L_LEAVE] = np.inf
    lead[traffic.L_SI] = np.searchsorted(fleet.road.stop_pos, lead[traffic.L_S], "right")
    lead[traffic.L_LI] = np.searchsorted(fleet.road.light_pos, lead[traffic.L_S], "right")


@pytest.mark.parametrize("driver", ["idm", "koopman:17"])
def test_a_collision_is_counted_and_costs_the_collision_penalty(driver):
    env = SpeedAdvisoryEnv(driver=driver, traffic=True, collision_penalty=70.0)
    env.reset(seed=3)
    while env.fleet.v[0] < 8.0:
        env.step(np.ones(1, dtype=np.float32))
    _cut_in(env, 1.0)  # too close to stop at the emergency deceleration
    _, reward, *_, info = env.step(np.ones(1, dtype=np.float32))
    assert info["violations"]["collisions"] == 1 == info["traffic"]["collisions"]
    assert info["rewards"]["collision"] == -70.0
    assert reward == pytest.approx(sum(info["rewards"].values()), rel=1e-12)
    _, _, *_, info = env.step(np.ones(1, dtype=np.float32))
    assert info["rewards"]["collision"] == 0.0  # one collision, counted once


def test_no_collision_and_no_collision_term_without_traffic():
    env = SpeedAdvisoryEnv(driver="idm")
    env.reset(seed=3)
    _, _, *_, info = env.step(np.ones(1, dtype=np.float32))
    assert info["rewards"]["collision"] == 0.0 and info["violations"]["collisions"] == 0


def test_the_compiled_step_observes_the_leader_as_the_fleet_does():
    vec = SpeedAdvisoryVectorEnv(num_envs=4, driver="koopman:population", traffic=True)
    obs, _ = vec.reset(seed=8)
    for _ in range(120):
        obs, *_ = vec.step(np.full((4, 1), 0.3, dtype=np.float32))
    assert vec.fleet.lead[:, traffic.L_PRESENT].any()
    np.testing.assert_array_equal(obs, vec.fleet.observe())


def test_collision_penalty_must_be_a_finite_non_negative_number():
    with pytest.raises(ValueError, match="collision_penalty"):
        EnvConfig.from_kwargs(collision_penalty=-1.0)


def test_the_compiled_people_meet_leaders_as_the_driver_object_does():
    """``human:<id>`` runs its periods compiled (``sample.person_period``); forced onto the
    sample-by-sample path of driver objects (``commanded_sample``) it gives the same trip
    with leaders."""
    actions = np.random.default_rng(5).uniform(-1, 1, 300)
    compiled = SpeedAdvisoryEnv(driver="human:17", traffic=True)
    by_sample = SpeedAdvisoryEnv(driver="human:17", traffic=True)
    by_sample.fleet._people = None
    a, info_a = _rollout(compiled, 21, actions)
    b, info_b = _rollout(by_sample, 21, actions)
    np.testing.assert_array_equal(a, b)
    assert info_a["traffic"] == info_b["traffic"] and info_a["traffic"]["following_s"] > 0


@pytest.mark.parametrize("driver", ["koopman:17", "human:17", "idm"])
def test_the_track_gives_the_gap_at_every_sample_instant(driver):
    env = SpeedAdvisoryEnv(driver=driver, traffic=True)
    env.reset(seed=4)
    fleet = env.fleet
    seen = 0
    for _ in range(300):
        _, _, term, trunc, _ = env.step(np.zeros(1, dtype=np.float32))
        gaps = fleet.leader_gaps()[0]
        assert gaps.shape == (fleet.k + 1,)
        if fleet.lead[0, traffic.L_PRESENT] and np.isfinite(gaps).all():
            assert gaps[-1] == fleet.lead[0, traffic.L_GAP]  # the period's last gap
            assert np.all(gaps > 0.0)
            seen += 1
        if term or trunc:
            break
    assert seen > 10
    free = SpeedAdvisoryEnv(driver=driver)
    free.reset(seed=4)
    free.step(np.zeros(1, dtype=np.float32))
    assert np.isnan(free.fleet.leader_gaps()).all()
