"""Which matched pair an agent acts on when several match (``partner``, docs/behaviour.md 5 step 2).

Hand-made situations as in tests/test_learners.py: three agents on a two-row grid, agent 1 (k=0)
with two open pairs ``(s_0, s_l)``, each pair's ``Q_aug`` preferring a different action, epsilon 0,
one joint step (``max_steps=1``); the action agent 1 took is read off its stage-1 window counts.
``er_n = 0`` keeps the detector off, so the only pairs are the ones opened here by hand.
"""

from __future__ import annotations

import hashlib
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from deepcq.runs import run as runmod
from deepcq.envs.game import maze_game, pursuit_game
from deepcq.methods import get_method
from deepcq.params import PARTNERS, Params, Prelearn
from deepcq.results import Prelearned
from deepcq.tabular import kernels, sparse
from deepcq.tabular.learner import CQLearner, run_trial

ROOT = Path(__file__).resolve().parents[1]
L, D, R, U = 0, 1, 2, 3
# k=0 on cell 0 (row 0, col 0); k=1 on cell 5 (row 1, col 0), 1 away; k=2 on cell 9 (row 1, col 4), 5 away
NEAR_FIRST = "@goal 1 0,4\n@goal 2 1,2\n@goal 3 1,2\n1....\n2...3\n"
# the same distances with the agents' numbers swapped: the nearer agent is the second match
NEAR_SECOND = "@goal 1 0,4\n@goal 2 1,2\n@goal 3 1,2\n1....\n3...2\n"
# k=0 in the middle of row 0, k=1 and k=2 both 2 away
EQUAL = "@goal 1 1,0\n@goal 2 1,2\n@goal 3 1,2\n2.1.3\n.....\n"
SEEDS = range(12)


def config(*overrides: str) -> dict:
    from hydra import compose, initialize_config_dir
    from omegaconf import OmegaConf

    with initialize_config_dir(version_base="1.3", config_dir=str(ROOT / "configs")):
        return OmegaConf.to_container(compose(config_name="config", overrides=list(overrides)), resolve=True)


def three(layout, partner, seed, acts, er=-1.0, method="gpcq"):
    """A learner of ``layout`` with pairs ``(s_0, s_l)`` open for both other agents, pair ``l``
    preferring action ``acts[l]``; returns it before its one step."""
    game = maze_game(layout, max_steps=1)
    shape = (3, game.n_states, 4)
    pre = Prelearned(np.zeros(shape), np.full(shape, er), np.zeros(shape, np.int64), np.zeros((3, 1), np.int64))
    lrn = CQLearner(game, get_method(method), Params(epsilon=0.0, partner=partner), pre, seed)
    s0 = int(game.starts[0])
    for l in (1, 2):
        lrn.augment(0, s0, int(game.starts[l]))
        lrn.q_aug(0, s0, int(game.starts[l]))[acts[l]] = 1.0
    return lrn, game, s0


def acted(lrn, s0):
    """The action agent 1 took from ``s0`` in the one step run."""
    w = lrn.state.w1_n[0, s0 * 4: s0 * 4 + 4]
    assert w.sum() == 1
    return int(np.argmax(w))


def row(lrn, game, l):
    return sparse.lookup(lrn.state.aug_keys, lrn.state.aug_rows,
                         kernels.aug_key(0, int(game.starts[0]), int(game.starts[l]), game.n_states))


def set_window(lrn, game, l, a, values):
    """Agent 1's stage-2 window of ``(s_0, a, s_l)``, full, as the detector would have left it."""
    st = lrn.state
    n_s = game.n_states
    key = ((0 * n_s + int(game.starts[0])) * 4 + a) * n_s + int(game.starts[l])
    r = st.w2_used[0]
    st.w2_used[0] += 1
    sparse.insert(st.w2_keys, st.w2_rows, key, r)
    st.w2_buf[r] = values
    st.w2_n[r] = len(values)


def taken(layout, partner, prepare=lambda lrn, game: None, acts=(None, R, U)):
    """The action agent 1 took under ``partner`` over several seeds."""
    out = set()
    for seed in SEEDS:
        lrn, game, s0 = three(layout, partner, seed, acts)
        prepare(lrn, game)
        lrn.train(1)
        out.add(acted(lrn, s0))
    return out


def test_random_draws_either_pair():
    """The thesis's rule (Algorithm 4.1 line 9): over seeds, agent 1 acts on both pairs."""
    assert taken(NEAR_FIRST, "random") == {R, U}


@pytest.mark.parametrize("layout, action", [(NEAR_FIRST, R), (NEAR_SECOND, U)])
def test_nearest_acts_on_the_closer_agent(layout, action):
    """Pair l=1 says right, l=2 says up; the agent one cell away wins, whichever its number."""
    assert taken(layout, "nearest") == {action}


def test_nearest_draws_among_equally_near_agents():
    assert taken(EQUAL, "nearest") == {R, U}


def test_significant_prefers_the_stronger_stage_2_evidence():
    """Pair l=1's window is noisy (finite t), pair l=2's a constant collision (|t| = inf)."""
    noisy = np.array([-1.0, -10.0] * 10)
    collide = np.full(20, -10.0)

    def windows(lrn, game):
        set_window(lrn, game, 1, L, noisy)
        set_window(lrn, game, 2, D, collide)
    assert taken(NEAR_FIRST, "significant", windows) == {U}


def test_significant_breaks_infinite_ties_by_the_reward_difference():
    """Both windows constant (|t| = inf): the collision (-10 against ER -1) beats the wait (0)."""
    def windows(lrn, game):
        set_window(lrn, game, 1, L, np.full(20, -10.0))
        set_window(lrn, game, 2, R, np.zeros(20))
    assert taken(NEAR_FIRST, "significant", windows) == {R}


def test_significant_ranks_a_pair_without_a_full_window_last():
    def windows(lrn, game):
        set_window(lrn, game, 2, R, np.array([-1.0, -2.0] * 10))
    assert taken(NEAR_FIRST, "significant", windows) == {U}
    assert taken(NEAR_FIRST, "significant") == {R, U}  # neither has a window: a tie


def test_experienced_prefers_the_pair_updated_most_and_counts_every_match():
    def experience(lrn, game):
        lrn.state.aug_n[row(lrn, game, 2)] = 3
    assert taken(NEAR_FIRST, "experienced", experience) == {U}
    assert taken(NEAR_FIRST, "experienced") == {R, U}  # both fresh: a tie
    lrn, game, _ = three(NEAR_FIRST, "experienced", 0, (None, R, U))
    lrn.train(1)
    assert [lrn.state.aug_n[row(lrn, game, l)] for l in (1, 2)] == [1, 1]  # both matched pairs learned


def test_the_mlp_backend_takes_the_rule():
    """The neural loop calls the same step: ``nearest`` there acts on the closer agent too, in every
    one-step episode, where ``random`` acts on both pairs (the offsets keep each pair's preference)."""
    import torch

    from deepcq.neural import MLPConfig, build_cq

    torch.set_num_threads(1)
    game = maze_game(NEAR_SECOND, max_steps=1)
    shape = (3, game.n_states, 4)
    pre = Prelearned(np.zeros(shape), np.full(shape, -1.0), np.zeros(shape, np.int64), np.zeros((3, 1), np.int64))
    s0 = int(game.starts[0])
    taken = {}
    for partner in ("random", "nearest"):
        cfg = MLPConfig(prelearn_episodes=0, hidden=(8,), batch_size=4, warmup=4)
        lrn, _ = build_cq(game, get_method("gpcq"), Params(epsilon=0.0, partner=partner), 0, cfg, pre=pre)
        for l, a in ((1, R), (2, U)):
            lrn.open_pair(0, s0, int(game.starts[l]))
            lrn.h_off[0, lrn.aug_row(0, s0, int(game.starts[l])), a] += 100.0  # the pair's Q_aug prefers a
        lrn._push()
        list(lrn.train(16))
        w = lrn.w1_n[0, 0, s0 * 4: s0 * 4 + 4]
        assert w.sum() == 16
        taken[partner] = {a for a in range(4) if w[a] > 0}
    assert taken == {"random": {R, U}, "nearest": {U}}


# -- the default is the thesis's: the records of before the option ----------------------------

def _digest(result) -> str:
    h = hashlib.sha256()
    for a in (result.steps, result.truncated, result.collisions, result.returns, result.augmented,
              result.tables["aug_pairs"], result.tables["aug_q"]):
        h.update(np.ascontiguousarray(a).tobytes())
    return h.hexdigest()[:16]


@pytest.mark.parametrize("game, method, digest", [
    (lambda: maze_game("tunnel_to_goal3"), "gpcq", "1b9d1a20aff8d433"),
    (lambda: maze_game("tunnel_to_goal3"), "cq", "2199900b738ec75f"),
    (lambda: pursuit_game(7, max_steps=1000), "gpcqbd", "c343feed1b32578d"),
])
def test_default_gives_the_records_of_before_the_option(game, method, digest):
    """Digests of runs made by the code before ``partner`` existed (commit 89ba3d7): the default
    draws the same random numbers in the same order. Three agents, so several pairs do match."""
    params = Params(episodes=300, prelearn=Prelearn(episodes=1000))
    assert params.partner == "random"
    assert _digest(run_trial(game(), get_method(method), params, 0)) == digest


def test_default_run_equals_explicit_random_and_differs_from_nearest(tmp_path):
    """Through :func:`deepcq.runs.run.run`: a config without the key (an old one) and ``partner=random``
    give identical records; ``nearest`` gives others on a game where pairs do compete."""
    base = config("method=gpcq", "env=tunnel_to_goal3", "trials=2", "episodes=300", "prelearn.episodes=1000",
                  "progress=false", f"cache_dir={tmp_path / 'cache'}")
    old = {k: v for k, v in base.items() if k != "partner"}
    recs = {}
    for name, cfg in (("old", old), ("random", {**base, "partner": "random"}),
                      ("nearest", {**base, "partner": "nearest"})):
        runmod.run(cfg, tmp_path / name, log=lambda *_: None)
        recs[name] = [runmod.load_records(tmp_path / name, i) for i in range(2)]
    for a, b in zip(recs["old"], recs["random"]):
        assert all(np.array_equal(a[f], b[f]) for f in runmod.RECORD_FIELDS)
    assert any(not np.array_equal(a["steps"], b["steps"]) for a, b in zip(recs["random"], recs["nearest"]))


def test_an_old_run_directory_resumes_under_the_default(tmp_path):
    """A run made before the key existed (no ``partner`` in its config.yaml) ran the default."""
    import yaml

    cfg = config("method=cq", "env=tunnel_to_goal", "trials=1", "episodes=20", "prelearn.episodes=200",
                 "progress=false", f"cache_dir={tmp_path / 'cache'}")
    runmod.run(cfg, tmp_path / "run", log=lambda *_: None)
    path = tmp_path / "run" / "config.yaml"
    path.write_text(yaml.safe_dump({k: v for k, v in cfg.items() if k != "partner"}, sort_keys=False))
    runmod.run({**cfg, "trials": 2, "resume": True}, tmp_path / "run", log=lambda *_: None)
    with pytest.raises(runmod.ConfigError, match="partner"):
        runmod.run({**cfg, "partner": "nearest", "resume": True}, tmp_path / "run", log=lambda *_: None)


# -- validation ----------------------------------------------------------------------------------

def test_bad_partner_is_one_line_and_exit_2(tmp_path):
    proc = subprocess.run([sys.executable, "train.py", f"hydra.run.dir={tmp_path}", "experiment=quick", "partner=foo"],
                          cwd=ROOT, capture_output=True, text=True, timeout=300)
    err = proc.stderr.strip().splitlines()
    assert proc.returncode == 2 and len(err) == 1, proc.stderr
    assert f"partner must be one of {', '.join(PARTNERS)}, got 'foo'" in err[0]
    assert not tmp_path.exists() or not any(tmp_path.iterdir())


def test_partner_does_not_change_the_prelearning_cache_key():
    from deepcq.prelearning import game_digest

    game = maze_game("tunnel_to_goal3")
    a, b = Params(), Params(partner="nearest")
    assert game_digest(game, a.prelearn, 0) == game_digest(game, b.prelearn, 0)


def test_rule_codes_match_the_kernels():
    codes = {"random": kernels.RANDOM, "nearest": kernels.NEAREST, "significant": kernels.SIGNIFICANT,
             "experienced": kernels.EXPERIENCED}
    assert {p: Params(partner=p).partner_code for p in PARTNERS} == codes
    with pytest.raises(ValueError, match="partner must be one of random, nearest"):
        Params(partner="closest")


# -- the study (python -m deepcq.extensions partner) ---------------------------------------------

def test_study_page_on_a_tiny_budget_keeps_other_sections(tmp_path):
    """Two trials of 30 episodes: a table row per rule, the command on the page, and a second study's
    section left as it was when the partner section is rewritten."""
    from deepcq.studies import extensions

    page = tmp_path / extensions.PAGE
    page.write_text(extensions.HEADER + "\n<!-- study other -->\n## Other\n\nkept\n<!-- end other -->\n")
    argv = ["partner", "trials=2", "games=pursuit3", "methods=gpcq", "episodes=30", "prelearn.episodes=200",
            f"out={tmp_path / 'out'}", f"docs={tmp_path}"]
    for _ in range(2):  # the second time every cell is read, not rerun, and the section replaced in place
        assert extensions.main(argv) == 0
    text = page.read_text()
    assert text.count("## Which partner") == 1 and "## Other\n\nkept" in text
    assert "`python -m deepcq.extensions partner trials=2 games=pursuit3" in text
    rows = [ln for ln in text.splitlines() if ln.startswith("| gpcq |")]
    assert [r.split(" | ")[1] for r in rows] == list(PARTNERS)
    assert all(r.endswith("| 2 |") for r in rows)  # trials


def test_study_refuses_bad_arguments_in_one_line(capsys):
    from deepcq.studies import extensions

    for argv, msg in ((["nope"], "the first argument must be a study"),
                      (["partner", "games=isr"], "unknown game 'isr'"),
                      (["partner", "partner=nearest"], "is what the partner study varies")):
        assert extensions.main(argv) == 2
        err = capsys.readouterr().err.strip().splitlines()
        assert len(err) == 1 and msg in err[0], err


# -- the headline of docs/extensions.md, "Which partner" -------------------------------------------

def _rule_vs_random(tmp_path, method, game, rule, trials, *extra):
    """``(mean steps of rule / of random, Welch's p)`` of reproduce's cell of ``(method, game)``."""
    from deepcq.studies.compare import final_steps, statistics
    from deepcq.studies.reproduce import cell_config

    finals = {}
    for p in ("random", rule):
        d = tmp_path / f"{method}-{game}-{p}-{trials}"
        runmod.run(cell_config(method, game, trials, [f"partner={p}", *extra]), d, log=lambda *_: None)
        finals[p] = final_steps(d)
    p_value, _ = statistics(finals["random"], finals[rule])
    return finals[rule].mean() / finals["random"].mean(), p_value


def test_significant_cuts_gpcq_steps_on_tunnel_to_goal3_reduced(tmp_path):
    """The page's clearest gain on a small budget (10 trials of 3,000 episodes; 50 x 10,000: 0.54 x)."""
    ratio, p = _rule_vs_random(tmp_path, "gpcq", "tunnel_to_goal3", "significant", 10, "episodes=3000")
    assert ratio < 0.75 and p < 1e-3, (ratio, p)


@pytest.mark.slow
def test_partner_headline_on_reduced_budget(tmp_path):
    """docs/extensions.md, "Which partner", on 20 trials (the page: 50) of the thesis's protocol: ``significant`` has fewer steps than ``random`` for CQ and GPCQ on TunnelToGoal3
    at the page's Bonferroni level, and no rule is better everywhere: ``nearest`` and ``experienced``
    make GPCQ slower on the original's pursuit pattern 5."""
    level = 0.05 / 84
    for method in ("cq", "gpcq"):
        ratio, p = _rule_vs_random(tmp_path, method, "tunnel_to_goal3", "significant", 20)
        assert ratio < 0.9 and p < level, (method, ratio, p)
    for rule in ("nearest", "experienced"):
        ratio, p = _rule_vs_random(tmp_path, "gpcq", "pursuit_id5", rule, 20)
        assert ratio > 1.5 and p < level, (rule, ratio, p)
