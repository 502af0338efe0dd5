"""The POGEMA-like family of issue 31 (deepcq/envs/mapf.py) and its reference planner (deepcq/envs/planner.py)."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from deepcq.envs import mapf, planner
from deepcq.envs.dynamics import joint_step
from deepcq.envs.game import maze_game
from deepcq.envs.solve import distances_from, lower_bound_steps


def _fresh(kind, size, seed, density=mapf.DEFAULT_DENSITY):
    """A map built anew, past the cache."""
    return mapf._make_map.__wrapped__(kind, size, seed, density)


@pytest.mark.parametrize("kind", mapf.KINDS)
@pytest.mark.parametrize("size", [16, 32])
def test_maps_are_deterministic_connected_and_differ_by_seed(kind, size):
    a, b = _fresh(kind, size, 7), _fresh(kind, size, 7)
    assert np.array_equal(a.free, b.free) and np.array_equal(a.game.nbr, b.game.nbr)
    assert a.free.shape == (size, size) and a.game.n_cells == a.free.sum()
    assert (a.distances >= 0).all()  # one component: every free cell reaches every other
    assert (a.distances[np.arange(a.n_free), np.arange(a.n_free)] == 0).all()
    others = [_fresh(kind, size, s).free for s in (8, 9, 1_000_007)]
    assert not all(np.array_equal(a.free, o) for o in others)
    pa, pb = mapf.place(a, 8, 3), mapf.place(b, 8, 3)
    assert np.array_equal(pa.starts, pb.starts) and np.array_equal(pa.goals, pb.goals)
    assert not np.array_equal(mapf.place(a, 8, 4).starts, pa.starts)


def test_random_maps_have_pogema_density_and_mazes_have_corridors():
    dens = [1 - mapf.make_map("random", 20, s).free.mean() for s in range(16)]
    assert 0.29 < np.mean(dens) < 0.45  # 0.3 drawn, plus the cells cut off from the largest component
    def corridors(m):  # share of free cells with at most two free neighbours
        return ((m.game.nbr != np.arange(m.n_free)[:, None]).sum(axis=1) <= 2).mean()

    mazes = [mapf.make_map("maze", 20, s) for s in range(16)]
    assert np.mean([corridors(m) for m in mazes]) > 0.45  # random maps of density 0.3: 0.37
    assert mapf.make_map("maze", 20, 1) is mazes[1]  # cached


def test_train_and_held_out_seeds_are_disjoint_and_overlap_is_refused():
    train, held = mapf.map_seeds("train", 2048), mapf.map_seeds("held_out", 128)
    assert train[0] == 0 and held[0] == mapf.HELD_OUT_START and len(set(train) & set(held)) == 0
    mapf.check_disjoint(train, held)
    assert {mapf.make_map("maze", 16, int(s)).split for s in held[:3]} == {"held_out"}
    with pytest.raises(ValueError, match="both the training and the held-out set"):
        mapf.check_disjoint([1, 2, mapf.HELD_OUT_START], [mapf.HELD_OUT_START, mapf.HELD_OUT_START + 1])
    with pytest.raises(ValueError, match="training seed 1000005 is a held-out map"):
        mapf.check_disjoint([1, 1_000_005], [mapf.HELD_OUT_START])
    with pytest.raises(ValueError, match="held-out seed 3 is a training map"):
        mapf.check_disjoint([1], [3])
    with pytest.raises(ValueError, match="reach the held-out range"):
        mapf.map_seeds("train", 10, start=mapf.HELD_OUT_START - 5)


@pytest.mark.parametrize("kind, size, n", [("maze", 20, 64), ("random", 16, 32), ("rooms", 32, 16), ("maze", 16, 2)])
def test_placements_are_distinct_free_reachable_and_make_the_same_game_as_maze_game(kind, size, n):
    for m, p in mapf.episodes(kind, size, n, n_maps=4, split="held_out", episode_seed=5):
        cells = np.concatenate([p.starts, p.goals])
        assert len(set(cells.tolist())) == 2 * n and cells.min() >= 0 and cells.max() < m.n_free
        assert (m.distances[p.starts, p.goals] > 0).all()
        g = mapf.episode_game(m, p)
        assert g.max_steps == 128 and g.n_agents == n
        assert all(d > 0 for d in [int(distances_from(g, int(s))[t]) for s, t in zip(g.starts, g.goals)])
        ref = maze_game(mapf.episode_layout(m, p), max_steps=128)
        for field in ("free", "cell_index", "cell_rc", "nbr", "starts", "goals", "rewards"):
            assert np.array_equal(getattr(g, field), getattr(ref, field)), field
        assert lower_bound_steps(g) == int(m.distances[p.starts, p.goals].max())


def _small_map():
    """A 16 x 16 open map with a few obstacles: a large component, and a cut-off pocket at the corner."""
    free = np.ones((16, 16), dtype=bool)
    free[5, 7] = False
    free[0, 14] = free[1, 15] = False  # cuts the corner cell (0, 15) off: it must become an obstacle
    return mapf.map_from_grid(free, "hand")


@pytest.mark.parametrize("bad, match", [
    (lambda: mapf.make_map("maze", 15), "size must be an integer in 16..32, got 15"),
    (lambda: mapf.make_map("maze", 33), "size must be an integer in 16..32, got 33"),
    (lambda: mapf.make_map("warehouse", 20), "unknown map kind 'warehouse'; allowed: maze, random, rooms"),
    (lambda: mapf.make_map("random", 20, 0, 0.7), r"density must be a number in \[0, 0.5\], got 0.7"),
    (lambda: mapf.make_map("maze", 20, -1), "map_seed must be an integer >= 0, got -1"),
    (lambda: mapf.place(mapf.make_map("maze", 20, 0), 1, 0), "n_agents must be an integer in 2..64, got 1"),
    (lambda: mapf.place(mapf.make_map("maze", 20, 0), 65, 0), "n_agents must be an integer in 2..64, got 65"),
    (lambda: mapf.place(mapf.make_map("random", 16, 0, 0.5), 64, 0), "n_agents=64 needs 128 distinct free cells"),
    (lambda: mapf.map_seeds("test", 3), "unknown split 'test'; allowed: train, held_out"),
    (lambda: mapf.map_from_grid("..x\n..."), "a map string needs equal rows"),
    (lambda: mapf.observe(_small_map(), [0, 300], [1, 2]), r"positions must be cell indices in 0\.\.251"),
    (lambda: planner.plan(mapf.episode_game(_small_map(), mapf.place(_small_map(), 2, 0)), restarts=-1),
     "restarts must be an integer >= 0, got -1"),
])
def test_bad_input_is_one_line_naming_the_value(bad, match):
    with pytest.raises(ValueError, match=match) as err:
        bad()
    assert "\n" not in str(err.value)


def test_observation_shape_and_channels_on_a_hand_made_map():
    m = _small_map()
    assert m.n_free == 16 * 16 - 4 and not m.free[0, 15]
    c = lambda r, col: int(m.game.cell_index[r, col])  # noqa: E731
    pos = np.array([c(5, 5), c(3, 5), c(0, 0)])
    goals = np.array([c(5, 12), c(7, 4), c(2, 2)])
    obs = mapf.observe(m, pos, goals)
    assert obs.shape == (3, 4, 11, 11) and obs.dtype == np.float32
    me = obs[0]
    assert me[0, 5, 7] == 1 and me[0].sum() == 1  # the obstacle (5,7), two to the right; nothing else in view
    assert me[1, 5, 5] == 1 and me[1, 3, 5] == 1 and me[1, 0, 0] == 1 and me[1].sum() == 3  # itself, agents 1, 2
    assert me[2, 5, 10] == 1 and me[2].sum() == 1  # goal 7 columns right: projected onto the border
    assert me[3, 5, 5] == 0 and me[3, 5, 6] == pytest.approx(0.1) and me[3, 5, 4] == pytest.approx(-0.1)
    assert me[3, 5, 7] == -1  # the obstacle
    assert obs[1, 2, 9, 4] == 1 and obs[1, 2].sum() == 1  # agent 1 (3,5), goal (7,4) in view: offset (+4, -1)
    corner = obs[2]  # at (0,0): POGEMA's frame of obstacles one cell outside, empty beyond
    assert (corner[0, 4, 4:] == 1).all() and (corner[0, 4:, 4] == 1).all() and corner[0, :4].sum() == 0
    assert (corner[3, :5] == -1).all() and corner[2, 7, 7] == 1
    assert mapf.observe(m, pos, goals, cost_to_go=False).shape == (3, 3, 11, 11)
    batch = np.stack([pos, pos[::-1], np.array([c(9, 9), c(9, 10), c(15, 15)])])
    out = mapf.observe(m, batch, goals)
    assert out.shape == (3, 3, 4, 11, 11)
    for b in range(3):
        assert np.array_equal(out[b], mapf.observe(m, batch[b], goals))


def test_table_size_and_the_docstring_figures():
    one = mapf.table_size(100, n_maps=3)
    assert one["entries"] == 100 * 100 * 3 and one["bytes"] == one["entries"] * 4 * 8
    two = mapf.table_size(100, n_maps=1, n_agents=2)
    assert two["states"] == 100**2 and two["entries"] == 100**4 and two["bytes"] == 100**4 * 32
    documented = {tuple(t[:2]): t[2:] for t in (line.split() for line in mapf.__doc__.splitlines())
                  if len(t) == 11 and t[0] in mapf.KINDS}
    measured = {tuple(t[:2]): t[2:] for t in (line.split() for line in mapf.table_report(sample=64)[1:])}
    assert documented == measured and len(measured) == 4  # the module docstring's table is the function's


def _check_plan(game, p):
    assert p.complete and planner.plan_problems(game, p.paths) == []
    for k in range(game.n_agents):
        path, goal = p.paths[k], game.goals[k]
        if p.arrival[k] >= 0:
            first = int(np.flatnonzero(path == goal)[0])
            assert first == p.arrival[k] and (path[first:] == goal).all()  # the cost is the path's length
            assert p.arrival[k] >= int(distances_from(game, int(game.starts[k]))[goal])
        else:
            assert goal not in path
    run = planner.execute(game, p.paths)
    assert run["as_planned"] and run["collisions"] == 0 and np.array_equal(run["arrival"], p.arrival)


@pytest.mark.parametrize("kind, size, n", [("maze", 20, 8), ("maze", 20, 24), ("random", 16, 8), ("rooms", 20, 6)])
def test_planner_plans_are_valid_under_the_family_rules(kind, size, n):
    for m, pl in mapf.episodes(kind, size, n, n_maps=3, episode_seed=1):
        game = mapf.episode_game(m, pl)
        p = planner.plan(game)
        _check_plan(game, p)
        r = planner.evaluate(game)
        assert r["soc"] >= r["lower_bound"] and r["soc_ratio"] >= 1.0
        assert r["agent_success"] == p.n_home / n and r["csr"] == float(p.n_home == n)


def test_planner_solves_easy_cases_and_orders_arrivals_into_a_dead_end():
    m = mapf.make_map("random", 16, 1_000_000, 0.1)
    for seed in range(4):
        r = planner.evaluate(mapf.episode_game(m, mapf.place(m, 4, seed)))
        assert r["csr"] == 1.0 and r["agent_success"] == 1.0 and r["as_planned"]
    # a dead-end corridor: agent 0's goal (1,6) shuts agent 1's (1,8) off, so agent 1 must pass first
    corridor = mapf.map_from_grid("""
        ##########
        #........#
        #.###.####
        #...#.####
        ##########
    """.replace(" ", ""))
    c = lambda r, col: int(corridor.game.cell_index[r, col])  # noqa: E731
    pl = mapf.Placement(starts=np.array([c(3, 5), c(3, 3)]), goals=np.array([c(1, 6), c(1, 8)]), episode_seed=0)
    game = mapf.episode_game(corridor, pl)
    first = planner.plan(game, order=[0, 1], restarts=0)  # agent 0 first: home at step 3, agent 1 shut off
    _check_plan(game, first)
    assert first.arrival[0] == 3 and first.arrival[1] == -1
    p = planner.plan(game, order=[0, 1], restarts=1)  # the next order puts agent 1 first
    _check_plan(game, p)
    assert p.n_home == 2 and p.orders_tried == 2 and p.order.tolist() == [1, 0]
    passed = int(np.flatnonzero(p.paths[1] == c(1, 6)).max())
    assert p.arrival[0] > passed and p.arrival[1] == 11  # agent 1 unhindered, agent 0 after it has passed


def test_plan_checker_catches_swaps_open_waits_and_jumps():
    m = _small_map()
    c = lambda r, col: int(m.game.cell_index[r, col])  # noqa: E731
    game = mapf.episode_game(m, mapf.Placement(np.array([c(8, 8), c(8, 9)]), np.array([c(1, 1), c(2, 2)]), 0))
    swap = np.array([[c(8, 8), c(8, 9)], [c(8, 9), c(8, 8)]])
    assert any("swap" in q for q in planner.plan_problems(game, swap))
    wait = np.array([[c(8, 8), c(8, 8)], [c(8, 9), c(7, 9)]])
    assert any("no wall to bump into" in q for q in planner.plan_problems(game, wait))
    jump = np.array([[c(8, 8), c(10, 8)], [c(8, 9), c(7, 9)]])
    assert any("jumps" in q for q in planner.plan_problems(game, jump))


@settings(max_examples=25, deadline=None)
@given(kind=st.sampled_from(mapf.KINDS), size=st.integers(16, 32), n=st.integers(2, 24),
       map_seed=st.sampled_from([0, 1, 2, mapf.HELD_OUT_START, mapf.HELD_OUT_START + 1]),
       episode_seed=st.integers(0, 10_000), action_seed=st.integers(0, 10_000))
def test_random_episodes_keep_agents_on_free_distinct_cells(kind, size, n, map_seed, episode_seed, action_seed):
    m = mapf.make_map(kind, size, map_seed)
    game = mapf.episode_game(m, mapf.place(m, n, episode_seed))
    rng = np.random.default_rng(action_seed)
    pos, active = game.starts.copy(), np.ones(n, dtype=bool)
    new_pos, reward, collided = np.empty(n, np.int64), np.empty(n), np.empty(n, bool)
    for _ in range(40):
        joint_step(game.nbr, game.cell_rc, game.goals, -1, game.rewards, pos, active, rng.integers(0, 4, n),
                   new_pos, reward, collided)
        rc = game.cell_rc[pos]
        assert m.free[rc[:, 0], rc[:, 1]].all()  # never inside a wall
        assert len(set(pos.tolist())) == n  # never inside each other
        assert (pos[~active] == game.goals[~active]).all()  # finished agents stay on their goals
