"""The env's worker process: one simulation per env, answered over a Pipe.

libsumo allows one simulation per process, but PettingZoo's seed test (and vectorized
training) wants several envs in one process. Each env therefore owns a ``multiprocessing``
worker (spawn context: no forked libsumo or thread state) that runs the simulation and
answers over a Pipe with numpy arrays. The cost is one pickled round trip per step (measured
by ``bench/bench_env.py``). Scripts using the env must guard their entry point with
``if __name__ == "__main__":`` and be files (spawn re-imports ``__main__``); a worker that
cannot start, or dies, is reported as :class:`WorkerDied` with its exit status and why.

Requests are ``(command, *args)``; answers ``("ok", value)`` or ``("error", traceback text)``.
The worker keeps SUMO loaded across resets (``SumoWorld.close(keep_loaded=True)``, then libsumo
``load``), and the lane geometry too (:class:`~cpm_traffic.rl.policy_agent.PolicyAgent`).
"""

from __future__ import annotations

import multiprocessing as mp
import signal
import time
import traceback
import weakref
from pathlib import Path

READY = "ready"


class WorkerDied(RuntimeError):
    """The env's worker process ended (or never started) while the env needed it."""


def serve(conn, cfg: dict) -> None:
    """The worker's loop (the spawn target): ``cfg`` has the scenario dict, the action mode,
    the observation, the reward and the task."""
    from cpm_traffic.rl.render import Renderer
    from cpm_traffic.rl.simulation import EnvRunner
    from cpm_traffic.sim.scenario import from_dict

    observation, reward, task = cfg["observation"], cfg["reward"], cfg["task"]
    runner = renderer = None
    busy = 0.0
    conn.send((READY, None))
    try:
        while True:
            try:
                msg = conn.recv()
            except (EOFError, OSError):
                break
            cmd, args = msg[0], msg[1:]
            try:
                if cmd == "close":
                    conn.send(("ok", None))
                    break
                if cmd == "reset":
                    (seed,) = args
                    if runner is not None:
                        runner.close(keep_sumo=True)
                        runner = None
                    sc = from_dict(cfg["scenario"]).override(seed=int(seed))
                    out = None
                    if cfg.get("record_dir"):
                        out = Path(cfg["record_dir"]) / f"seed_{int(seed)}"
                        sc = sc.override(record_states=True)
                    runner = EnvRunner(sc, cfg["action_mode"], out_dir=out)
                    runner.start()
                    task.reset(runner)
                    renderer = None
                    conn.send(("ok", (observation.observe_fleet(runner), runner.state())))
                elif cmd == "step":
                    t0 = time.perf_counter()
                    (actions,) = args
                    outcome = runner.env_step(actions)
                    task.update(runner, outcome)
                    rewards, terms = reward.reward(runner, outcome)
                    terminated = runner.terminate(outcome)
                    reply = ("ok", (observation.observe_fleet(runner), rewards, terms, terminated, outcome, runner.state()))
                    busy += time.perf_counter() - t0
                    conn.send(reply)
                elif cmd == "busy":  # seconds spent computing steps (the rest of a round trip is the Pipe)
                    conn.send(("ok", busy))
                elif cmd == "cpu":  # this process's CPU time (s)
                    conn.send(("ok", time.process_time()))
                elif cmd == "render":
                    if renderer is None:
                        renderer = Renderer(runner.world.lane_shapes())
                    d = runner.fleet.dynamics
                    bx, by, byaw, _, _ = runner.background_now()
                    conn.send(("ok", renderer.frame((d.x, d.y, d.yaw), runner.alive, (bx, by, byaw))))
                elif cmd == "place":
                    runner.place(*args)
                    conn.send(("ok", observation.observe_fleet(runner)))
                else:
                    raise ValueError(f"unknown command {cmd!r}")
            except Exception:
                conn.send(("error", traceback.format_exc()))
    finally:
        if runner is not None:
            try:
                runner.close()
            except Exception:
                pass
        conn.close()


def _why(exitcode) -> str:
    if exitcode is None:
        return "it is still running but closed its end of the pipe"
    if exitcode < 0:
        try:
            name = signal.Signals(-exitcode).name
        except ValueError:
            name = f"signal {-exitcode}"
        hint = " (killed: out of memory, or stopped by someone)" if name == "SIGKILL" else ""
        return f"killed by {name}{hint}"
    return f"exit code {exitcode}"


class WorkerClient:
    """The env's side of its worker: starts it, sends requests, stops it."""

    def __init__(self, cfg: dict):
        ctx = mp.get_context("spawn")
        parent, child = ctx.Pipe()
        self.proc = ctx.Process(target=serve, args=(child, cfg), daemon=True, name="cpm_traffic-env")
        self.proc.start()
        child.close()
        self.conn = parent
        self._finalizer = weakref.finalize(self, shutdown, self.proc, parent)
        try:
            status, _ = parent.recv()
        except (EOFError, OSError):
            self.proc.join(5.0)
            raise WorkerDied(
                f"the cpm_traffic env worker process could not start ({_why(self.proc.exitcode)}): spawn "
                "re-imports the main module, so run scripts from a file with an `if __name__ == \"__main__\":` "
                "guard (not from stdin); its traceback is on stderr above") from None
        assert status == READY

    def call(self, *msg):
        try:
            self.conn.send(msg)
            status, value = self.conn.recv()
        except (EOFError, OSError):
            self.proc.join(5.0)
            raise WorkerDied(f"the cpm_traffic env worker process died ({_why(self.proc.exitcode)}) during "
                             f"{msg[0]!r}; reset() starts a new one") from None
        if status != "ok":
            raise RuntimeError(f"cpm_traffic env worker failed:\n{value}")
        return value

    @property
    def alive(self) -> bool:
        return self.proc.is_alive()

    def close(self) -> None:
        self._finalizer()


def shutdown(proc, conn) -> None:
    """Stop a worker (finalizer: must not hold the env)."""
    try:
        if proc.is_alive():
            conn.send(("close",))
            if conn.poll(5.0):
                conn.recv()
    except (OSError, EOFError, BrokenPipeError):
        pass
    try:
        conn.close()
    except OSError:
        pass
    proc.join(5.0)
    if proc.is_alive():
        proc.terminate()
        proc.join(5.0)
    if proc.is_alive():
        proc.kill()
        proc.join()
