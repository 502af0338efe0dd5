"""POGEMA's own environment behind a pipe, for :mod:`deepcq.neural.pogema_bridge`.

pogema 1.4.0 pins ``gymnasium==0.28.1``, ``numpy<=1.26.4`` and ``pydantic<=1.9.1``; this project needs
gymnasium >= 1.0 and runs numpy 2 and pydantic 2, so the two cannot share one environment.  This
file is therefore run as a script (by path, never imported as part of ``deepcq``: it needs only the
standard library, numpy and pogema) by an interpreter that has pogema, and the bridge drives it over
stdin/stdout, one JSON object a line.

Requests and answers:

* ``{"cmd": "reset", "config": {...}}``: ``pogema_v0(GridConfig(**config))``, reset with the config's
  seed (as the benchmark's ``ProvideFutureTargetsWrapper`` does); answers ``moves`` (GridConfig.MOVES),
  ``global_obstacles`` (the padded grid), ``obs_radius``, ``pogema_version`` and the state below;
* ``{"cmd": "step", "actions": [...]}``: one step of POGEMA's env; answers the state, ``rewards``,
  ``terminated``, ``truncated`` and ``metrics`` (what POGEMA's own metric wrappers put in
  ``infos[0]["metrics"]`` at the end of the episode, else null);
* ``{"cmd": "close"}``: exit.

The state is each agent's ``obstacles`` and ``agents`` windows (POGEMA's observation), ``xy`` and
``target_xy`` (``global_xy``, ``global_target_xy`` of the MAPF observation: padded grid coordinates).
Any failure answers ``{"error": "one line"}``.
"""

import json
import sys


def _state(obs):
    return {"obstacles": [o["obstacles"].astype(int).tolist() for o in obs],
            "agents": [o["agents"].astype(int).tolist() for o in obs],
            "xy": [[int(v) for v in o["global_xy"]] for o in obs],
            "target_xy": [[int(v) for v in o["global_target_xy"]] for o in obs]}


def main() -> int:
    try:
        import pogema
        from pogema import GridConfig, pogema_v0
    except Exception as exc:  # answered on the first request
        failure = f"pogema does not import in {sys.executable}: {type(exc).__name__}: {str(exc).splitlines()[0] if str(exc) else ''}"
    else:
        failure = None
    env = None
    for line in sys.stdin:
        try:
            req = json.loads(line)
            if req["cmd"] == "close":
                return 0
            if failure:
                raise RuntimeError(failure)
            if req["cmd"] == "reset":
                cfg = dict(req["config"])
                cfg.setdefault("observation_type", "MAPF")
                env = pogema_v0(grid_config=GridConfig(**cfg))
                obs, _ = env.reset(seed=cfg.get("seed"))
                out = _state(obs)
                out.update(moves=[list(m) for m in env.grid_config.MOVES], obs_radius=env.grid_config.obs_radius,
                           global_obstacles=obs[0]["global_obstacles"].astype(int).tolist(),
                           pogema_version=getattr(pogema, "__version__", "unknown"))
            elif req["cmd"] == "step":
                obs, rewards, terminated, truncated, infos = env.step([int(a) for a in req["actions"]])
                out = _state(obs)
                out.update(rewards=[float(r) for r in rewards], terminated=[bool(t) for t in terminated],
                           truncated=[bool(t) for t in truncated],
                           metrics={k: float(v) for k, v in infos[0]["metrics"].items()} if "metrics" in infos[0] else None)
            else:
                raise ValueError(f"unknown request {req.get('cmd')!r}")
        except Exception as exc:  # one line back, the bridge raises it
            out = {"error": f"{type(exc).__name__}: {str(exc).splitlines()[0] if str(exc) else ''}"}
        sys.stdout.write(json.dumps(out) + "\n")
        sys.stdout.flush()
    return 0


if __name__ == "__main__":
    sys.exit(main())
