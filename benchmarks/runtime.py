"""Runtime benchmark: server overhead, chunk-boundary smoothness, concurrent clients.

  1. latency: per-update sample_actions time locally and through the policy server on
     loopback (127.0.0.1) at the `sim` preset's message sizes (ego 96x96x3 uint8, state 49,
     prefix (1,5,66), noise (1,25,66); reply (1,25,66)). server_overhead_ms = median over
     requests of (client round trip - server-measured inference), so inference variance
     cancels. Goal <= 5 ms. The policy is the real `sim`-preset Omega0Policy (random weights:
     inference cost is that of a trained one) when omega0.models imports, else a stand-in
     with the same message sizes; the table says which. A zero-cost stand-in line shows what
     the server alone costs (no inference competing for the CPU).
  2. boundary jerk: RMS second difference of executed (normalized) latents at chunk
     boundaries (every step where the executed source switches: old -> new chunk, prefix ->
     generated, blend -> new) relative to inside chunks, for no RTC/no blend, blend only, RTC only and
     RTC + blend (prefix 5 = the paper's 0.14 s inference at 30 Hz; overlap 3). The policy is
     a STAND-IN: a smooth trajectory whose chunks disagree by a random smooth offset (as
     independently sampled chunks do) and which, given a prefix, continues from it and
     converges to its own plan (as an RTC-trained policy does). Not a trained policy; with
     --jerk-checkpoint DIR the same ratios are measured for a trained checkpoint driving the
     simulator closed loop (--jerk-task, default pick_and_place).
  3. concurrency: N clients (default 8) for --duration s (default 60) sending sim-size
     requests to one server whose stand-in policy takes --standin-ms (default 5 ms, sleep,
     like a GPU call releasing the GIL); p50/p99 round trip and errors (goal: 0).

    python benchmarks/runtime.py [--json] [--duration 60] [--clients 8] [--updates 20] [--jerk-checkpoint DIR]
"""

from __future__ import annotations

import os

from omega0.threads import pin_threads

pin_threads(1)

import argparse  # noqa: E402
import json  # noqa: E402
import logging  # noqa: E402
import threading  # noqa: E402
import time  # noqa: E402

import numpy as np  # noqa: E402
import torch  # noqa: E402

from omega0.data.keys import IMAGE_EGO, STATE, TASK  # noqa: E402
from omega0.data.normalize import NormStats  # noqa: E402
from omega0.embodiment import ACTION_DIM, LATENT_DIM, get_embodiment  # noqa: E402
from omega0.runtime.client import PolicyClient, RemoteError  # noqa: E402
from omega0.runtime.executor import RecedingHorizonExecutor, get_executor_config  # noqa: E402
from omega0.runtime.server import PolicyServer, ServerConfig  # noqa: E402

EMBODIMENT = "g1_dex3"
H = 25
GOAL_OVERHEAD_MS = 5.0


def norm_stats() -> NormStats:
    rng = np.random.default_rng(0)
    S = get_embodiment(EMBODIMENT).state_dim
    action = rng.normal(size=(500, ACTION_DIM))
    action[:, LATENT_DIM:] = rng.uniform(size=(500, 2))
    return NormStats.from_arrays(rng.normal(size=(500, S)), action, EMBODIMENT)


def observation(t: int = 0) -> dict:
    rng = np.random.default_rng(t)
    return {IMAGE_EGO: rng.integers(0, 255, (96, 96, 3), dtype=np.uint8),
            STATE: rng.normal(size=get_embodiment(EMBODIMENT).state_dim).astype(np.float32),
            TASK: "pick up the apple and put it in the basket"}


class SleepPolicy:
    """Stand-in with the sim preset's message sizes; `cost_s` of GIL-free work per call."""

    def __init__(self, ns, cost_s: float) -> None:
        self.norm_stats, self.cost_s = ns, cost_s

    def sample_actions(self, observation, prefix=None, noise=None, steps=None):
        B = int(torch.as_tensor(observation[STATE]).reshape(-1, get_embodiment(EMBODIMENT).state_dim).shape[0])
        time.sleep(self.cost_s)
        out = torch.zeros(B, H, ACTION_DIM) if noise is None else torch.as_tensor(noise).clone() * 0.1
        if prefix is not None:
            out[:, : prefix.shape[1]] = torch.as_tensor(prefix)
        return out

    def reset(self):
        pass


class SmoothStandIn:
    """Smooth chunks that disagree between samples; honours an RTC prefix (see module doc)."""

    def __init__(self, ns, disagreement: float = 0.3, converge_steps: float = 4.0) -> None:
        self.norm_stats, self.dis, self.tau = ns, disagreement, converge_steps
        self.freq = np.linspace(0.02, 0.08, LATENT_DIM)
        self.phase = np.linspace(0, np.pi, LATENT_DIM)

    def sample_actions(self, observation, prefix=None, noise=None, steps=None):
        # the control step, from the state the executor normalized (an integer: rounding undoes the round trip)
        t0 = float(round(float(self.norm_stats.unnormalize_state(torch.as_tensor(observation[STATE]))[0, 0])))
        n = torch.as_tensor(noise).numpy()[0]  # (H, 66)
        j = np.arange(H)[:, None]
        plan = np.sin(2 * np.pi * self.freq * (t0 + j) + self.phase)  # (H, 64) the "true" motion
        plan = plan + self.dis * (n[0, :LATENT_DIM] + 0.05 * n[1, :LATENT_DIM] * j)  # this sample's error
        out = np.zeros((H, ACTION_DIM), np.float32)
        out[:, :LATENT_DIM] = plan
        out[:, LATENT_DIM:] = 0.5
        if prefix is not None and prefix.shape[1] > 0:
            p = torch.as_tensor(prefix).numpy()[0]
            M = p.shape[0]
            gap = p[-1, :LATENT_DIM] - plan[M - 1]
            k = np.arange(H - M)[:, None] + 1
            out[M:, :LATENT_DIM] = plan[M:] + gap * np.exp(-k / self.tau)  # continue from the prefix
            out[:M] = p
        return torch.from_numpy(out[None])

    def reset(self):
        pass


def bench_latency(policy, n: int) -> dict:
    rng = np.random.default_rng(0)
    noise = rng.standard_normal((1, H, ACTION_DIM)).astype(np.float32)
    prefix = rng.standard_normal((1, 5, ACTION_DIM)).astype(np.float32)
    obs = observation()
    obs[STATE] = np.asarray(policy.norm_stats.normalize_state(obs[STATE]), np.float32)  # as the executor sends it
    tobs = {IMAGE_EGO: torch.from_numpy(obs[IMAGE_EGO][None]), STATE: torch.from_numpy(obs[STATE][None]),
            TASK: [obs[TASK]]}
    local = []
    for _ in range(n + 2):
        t = time.perf_counter()
        with torch.inference_mode():
            policy.sample_actions(tobs, prefix=torch.from_numpy(prefix), noise=torch.from_numpy(noise))
        local.append(1e3 * (time.perf_counter() - t))
    local = local[2:]  # warm-up
    remote, overhead, inside, outside = [], [], [], []
    with PolicyServer(policy, ServerConfig(port=0)) as server, PolicyClient(server.url) as client:
        for i in range(n + 2):
            client.infer(obs, prefix=prefix, noise=noise)
            tm = client.last_timing
            if i >= 2:
                remote.append(tm["roundtrip_ms"])
                overhead.append(tm["roundtrip_ms"] - tm["infer_ms"])
                inside.append(tm["server_ms"] - tm["infer_ms"])  # decode, queue, hand-back in the server
                outside.append(tm["roundtrip_ms"] - tm["server_ms"])  # encode, socket, client threads
    return {"local_ms": float(np.median(local)), "remote_ms": float(np.median(remote)),
            "server_overhead_ms": float(np.median(overhead)), "overhead_p90_ms": float(np.percentile(overhead, 90)),
            "in_server_ms": float(np.median(inside)), "outside_server_ms": float(np.median(outside))}


JERK_VARIANTS = {"no_rtc_no_blend": {}, "blend_only": {}, "rtc_only": {"prefix": 5}, "rtc_blend": {"prefix": 5}}


def boundary_jerk(acts: np.ndarray, ex: RecedingHorizonExecutor, ns, overlap: int) -> dict:
    """RMS second difference of the executed normalized latents at chunk boundaries vs inside chunks."""
    z = np.asarray(ns.normalize_action(np.stack(acts)))[:, :LATENT_DIM]  # (T, 64) normalized latents
    d2 = z[2:] - 2 * z[1:-1] + z[:-2]  # d2[i] is centred on step i + 1
    boundary = np.zeros(len(d2), bool)
    for u in ex.updates[1:]:
        # every step where the executed source switches: old chunk -> new (t), prefix ->
        # generated (t + M), blend -> new chunk alone (t + M + O); a jump between s-1 and s
        # shows in the second differences centred on both
        t = u.arrival_step
        if t is None or u.dropped:
            continue
        for switch in {t, t + u.prefix_len, t + u.prefix_len + overlap}:
            for c in (switch - 1, switch):
                if 0 <= c - 1 < len(d2):
                    boundary[c - 1] = True
    rms_b = float(np.sqrt(np.mean(d2[boundary] ** 2)))
    rms_i = float(np.sqrt(np.mean(d2[~boundary] ** 2)))
    return {"boundary_rms": rms_b, "inside_rms": rms_i, "ratio": rms_b / rms_i}


def bench_jerk(ns, steps: int, seed: int = 0) -> dict:
    out = {}
    for name, extra in JERK_VARIANTS.items():
        cfg = get_executor_config(name, **extra)
        ex = RecedingHorizonExecutor(SmoothStandIn(ns), cfg, seed=seed)
        ex.reset("benchmark")
        acts = []
        for t in range(steps):
            obs = observation(t)
            obs[STATE][0] = t
            acts.append(ex.act(obs))
        out[name] = boundary_jerk(np.stack(acts), ex, ns, cfg.overlap)
    return out


def bench_jerk_checkpoint(checkpoint: str, task: str, steps: int, seed: int = 100) -> dict:
    """The same ratios for a trained checkpoint driving the simulator closed loop (one trial per variant,
    the same seed for all); executed actions are those the executor sent to the env."""
    from omega0.eval.rollout import load_checkpoint_policy
    from omega0.sim.env import HouseholdEnv

    policy = load_checkpoint_policy(checkpoint)
    out = {}
    with HouseholdEnv(task) as env:
        for name, extra in JERK_VARIANTS.items():
            cfg = get_executor_config(name, **extra)
            ex = RecedingHorizonExecutor(policy, cfg, seed=seed)
            obs = env.reset(seed=seed)
            ex.reset(obs[TASK])
            acts = []
            for _ in range(steps):
                a = ex.act(obs)
                acts.append(a)
                obs, _, terminated, truncated, _ = env.step(a)
                if terminated or truncated:
                    break
            ex.close()
            out[name] = boundary_jerk(np.stack(acts), ex, policy.norm_stats, cfg.overlap)
    return out


def bench_concurrency(ns, clients: int, duration: float, cost_s: float) -> dict:
    latencies: list[list[float]] = [[] for _ in range(clients)]
    errors = [0] * clients
    stop_at = time.perf_counter() + duration

    def run(i: int, url: str) -> None:
        rng = np.random.default_rng(i)
        obs = observation(i)
        noise = rng.standard_normal((1, H, ACTION_DIM)).astype(np.float32)
        prefix = rng.standard_normal((1, 5, ACTION_DIM)).astype(np.float32)
        try:
            with PolicyClient(url) as c:
                while time.perf_counter() < stop_at:
                    try:
                        a = c.infer(obs, prefix=prefix, noise=noise)
                        if a.shape != (1, H, ACTION_DIM) or not np.array_equal(a[0, :5], prefix[0]):
                            errors[i] += 1
                        latencies[i].append(c.last_timing["roundtrip_ms"])
                    except RemoteError:
                        errors[i] += 1
        except Exception:  # a dropped connection counts as an error
            logging.exception("client %d failed", i)
            errors[i] += 1

    with PolicyServer(SleepPolicy(ns, cost_s), ServerConfig(port=0)) as server:
        threads = [threading.Thread(target=run, args=(i, server.url)) for i in range(clients)]
        for th in threads:
            th.start()
        for th in threads:
            th.join(duration + 60)
        server_errors = server.errors
    lat = np.concatenate([np.asarray(x) for x in latencies]) if any(latencies) else np.zeros(1)
    return {"clients": clients, "duration_s": duration, "requests": int(sum(map(len, latencies))),
            "errors": int(sum(errors) + server_errors), "p50_ms": float(np.percentile(lat, 50)),
            "p99_ms": float(np.percentile(lat, 99)), "standin_ms": 1e3 * cost_s}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--json", action="store_true", help="print one JSON object as the last line")
    ap.add_argument("--duration", type=float, default=60.0, help="concurrency test length (s)")
    ap.add_argument("--clients", type=int, default=8)
    ap.add_argument("--updates", type=int, default=30, help="requests timed per latency measurement")
    ap.add_argument("--jerk-steps", type=int, default=400)
    ap.add_argument("--standin-ms", type=float, default=5.0, help="stand-in policy cost in the concurrency test")
    ap.add_argument("--jerk-checkpoint", default=None,
                    help="also measure boundary jerk with this trained checkpoint in the simulator")
    ap.add_argument("--jerk-task", default="pick_and_place", help="simulator task for --jerk-checkpoint")
    ap.add_argument("--policy", choices=("auto", "standin"), default="auto",
                    help="latency test policy: the sim-preset Omega0Policy when available (auto) or the stand-in")
    args = ap.parse_args()
    logging.basicConfig(level=logging.WARNING)
    torch.set_num_threads(1)
    ns = norm_stats()

    kind = "standin (sim message sizes)"
    policy = SleepPolicy(ns, args.standin_ms / 1e3)
    if args.policy == "auto":
        try:
            from omega0.models import Omega0Policy, get_config

            policy = Omega0Policy(get_config("sim"), ns).eval()
            kind = "Omega0Policy sim preset (random weights)"
        except ImportError as exc:
            print(f"(omega0.models unavailable: {exc}; using the stand-in)")
    lat = bench_latency(policy, args.updates)
    transport = bench_latency(SleepPolicy(ns, 0.0), max(args.updates, 50))  # what the server alone costs
    jerk = bench_jerk(ns, args.jerk_steps)
    jerk_trained = bench_jerk_checkpoint(args.jerk_checkpoint, args.jerk_task, args.jerk_steps) \
        if args.jerk_checkpoint else None
    conc = bench_concurrency(ns, args.clients, args.duration, args.standin_ms / 1e3)

    print(f"\n1. per-update latency, 127.0.0.1, policy: {kind}")
    print(f"   {'local ms':>10} {'server ms':>10} {'overhead ms':>12} {'overhead p90':>13} {'goal':>6}")
    print(f"   {lat['local_ms']:10.2f} {lat['remote_ms']:10.2f} {lat['server_overhead_ms']:12.2f} "
          f"{lat['overhead_p90_ms']:13.2f} {'<= ' + str(GOAL_OVERHEAD_MS):>6}")
    print(f"   overhead split: {lat['in_server_ms']:.2f} ms inside the server (decode, queue, hand-back), "
          f"{lat['outside_server_ms']:.2f} ms outside (encode, socket, client threads)")
    print(f"   zero-cost stand-in (transport, decode, validation, thread hand-off only): overhead "
          f"{transport['server_overhead_ms']:.2f} ms (p90 {transport['overhead_p90_ms']:.2f})")
    print(f"   load average {os.getloadavg()[0]:.1f} on {os.cpu_count()} CPUs")
    print(f"\n2. boundary jerk (stand-in smooth policy, {args.jerk_steps} steps; ratio = boundary / inside RMS)")
    print(f"   {'variant':<16} {'boundary':>9} {'inside':>9} {'ratio':>7}")
    for name, r in jerk.items():
        print(f"   {name:<16} {r['boundary_rms']:9.4f} {r['inside_rms']:9.4f} {r['ratio']:7.2f}")
    if jerk_trained:
        print(f"   trained checkpoint {args.jerk_checkpoint} closed loop in {args.jerk_task} (seed 100):")
        for name, r in jerk_trained.items():
            print(f"   {name:<16} {r['boundary_rms']:9.4f} {r['inside_rms']:9.4f} {r['ratio']:7.2f}")
    print(f"\n3. {conc['clients']} concurrent clients, {conc['duration_s']:.0f} s, stand-in policy "
          f"{conc['standin_ms']:.0f} ms")
    print(f"   {'requests':>9} {'p50 ms':>8} {'p99 ms':>8} {'errors':>7}")
    print(f"   {conc['requests']:9d} {conc['p50_ms']:8.2f} {conc['p99_ms']:8.2f} {conc['errors']:7d}")
    if args.json:
        print(json.dumps({"server_overhead_ms": lat["server_overhead_ms"],
                          "server_overhead_transport_ms": transport["server_overhead_ms"], "clients": conc["clients"],
                          "errors": conc["errors"], "p99_ms": conc["p99_ms"], "p50_ms": conc["p50_ms"],
                          "requests": conc["requests"], "duration_s": conc["duration_s"],
                          "local_ms": lat["local_ms"], "remote_ms": lat["remote_ms"], "latency_policy": kind,
                          "load_average": os.getloadavg()[0],
                          "jerk_ratio": {k: v["ratio"] for k, v in jerk.items()},
                          "jerk_ratio_trained": None if jerk_trained is None else
                          {k: v["ratio"] for k, v in jerk_trained.items()}}))


if __name__ == "__main__":
    main()
