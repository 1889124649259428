"""Why greedy ADRQN loses the T-maze it had solved: the greedy Q-values along the optimal path, during training.

One training run of a suite entry on ``TMaze-v0`` (the suite's own model, ``suite.build``); every ``--every`` steps,
for each cue, the greedy network (the weight average when the model keeps one, as ``predict(deterministic=True)``)
walks the optimal path (forward along the corridor, then the cued arm) and the script records, in return units
(after the inverse value rescaling):

- ``corridor gap``: the smallest ``Q(forward) - max(Q(up), Q(down))`` over the corridor's steps (the up/down moves
  are no-ops there: below 0, the greedy policy stops in the corridor);
- ``junction gap``: ``Q(cued arm) - max(Q(forward), Q(other arm))`` at the junction (forward waits there; below 0,
  the greedy policy waits or takes the wrong arm);
- ``Q(cued arm)`` at the junction (1 is its true value);
- ``success``: the greedy episode's own outcome from that cue (``ok``; ``wait``: no arm before the time limit;
  ``wrong``: the other arm).

A memory policy needs both gaps above 0 for both cues. With ``gamma = 0.99`` and a step cost of 0.01, the true
corridor gap of the optimal policy is only about 0.02 and the junction gap against waiting about 0.02 as well,
while the value rescaling ``h`` compresses values near 1 by about 3× (``h(1) - h(0.98) = 0.007``): the script
shows how close the learnt gaps stay to 0.

    python benchmarks/tmaze_gaps.py --algo adrqn_window32 --seed 2 --timesteps 50000 --every 2500

``--forced-corridor`` trains and probes on the same maze with the walk taken out (:class:`ForcedCorridor`: every
action in the corridor moves forward, so only the choice at the junction is the agent's): the memory part of the
task alone, 20 blank steps between the cue and the decision. ``--corridor-length`` changes that delay (the model
is still the suite's for ``TMaze-v0``: where a memory of 20 steps is not learnt, a shorter one shows where it
starts). ``--forget-bias 1`` sets the LSTMs' forget-gate biases to 1 before training (Gers et al. 2000;
Jozefowicz et al. 2015; PyTorch's own initialisation leaves them near 0, a memory that halves per step until learnt
otherwise).
"""

import argparse
import time

import gymnasium as gym
import numpy as np
import torch as th
from stable_baselines3.common.callbacks import BaseCallback
from stable_baselines3.common.env_util import make_vec_env

from sb3_adrqn import suite
from sb3_adrqn.envs import TMaze
from sb3_adrqn.wrappers import PrevActionWrapper

FORWARD, UP, DOWN = TMaze.FORWARD, TMaze.UP, TMaze.DOWN
#: TMaze-v0's corridor, as the registered env builds it (the suite's model is built for that env).
CORRIDOR: int = gym.spec("TMaze-v0").kwargs["corridor_length"]


class ForcedCorridor(gym.Wrapper):
    """The T-maze without the walk: any action in the corridor moves forward; at the junction the agent's own."""

    def step(self, action):
        maze = self.env.unwrapped
        if maze.position < maze.corridor_length:
            action = FORWARD
        return self.env.step(action)


def make_maze(forced: bool, corridor_length: int = CORRIDOR) -> gym.Env:
    maze = TMaze(corridor_length=corridor_length)
    return PrevActionWrapper(ForcedCorridor(maze) if forced else maze)


def _greedy_q(model, net, obs, state, start):
    tensor, _ = model.policy.obs_to_tensor(obs)
    with th.no_grad():
        q, state = net(tensor, state, th.tensor([float(start)]))
    return model._unrescale(q).squeeze(0).numpy(), state


def probe(model, cue: int, forced: bool = False, corridor_length: int = CORRIDOR) -> dict:
    """The gaps along the optimal path from ``cue`` and the greedy episode's outcome."""
    model.policy.sync_average()
    net = model.policy.q_net_average if model.policy.q_net_average is not None else model.policy.q_net
    env = make_maze(forced, corridor_length)
    seed = 0
    while True:  # a seed whose episode shows this cue
        obs, _ = env.reset(seed=seed)
        if env.unwrapped.cue == cue:
            break
        seed += 1
    state = net.initial_state(1)
    corridor = []
    for step in range(env.unwrapped.corridor_length):
        q, state = _greedy_q(model, net, obs, state, step == 0)
        corridor.append(q[FORWARD] - max(q[UP], q[DOWN]))
        obs, *_ = env.step(FORWARD)
    q, _ = _greedy_q(model, net, obs, state, False)
    cued, other = (UP, DOWN) if cue == 0 else (DOWN, UP)
    junction_gap = q[cued] - max(q[FORWARD], q[other])
    # The greedy episode itself.
    obs, _ = env.reset(seed=seed)
    state, start, outcome = None, np.array([True]), "wait"
    for _ in range(env.unwrapped.max_steps):
        action, state = model.predict(obs, state, episode_start=start, deterministic=True)
        obs, reward, terminated, truncated, _ = env.step(int(action))
        start = np.array([False])
        if terminated:
            outcome = "ok" if reward > 0 else "wrong"
            break
        if truncated:
            break
    return {"corridor": float(min(corridor)), "junction": float(junction_gap), "q_cued": float(q[cued]), "outcome": outcome}


class Probe(BaseCallback):
    def __init__(self, every: int, forced: bool = False, corridor_length: int = CORRIDOR) -> None:
        super().__init__()
        self.every, self.forced, self.corridor_length, self.rows = every, forced, corridor_length, []

    def _on_step(self) -> bool:
        if self.num_timesteps % self.every == 0:
            self.rows.append(
                (self.num_timesteps, [probe(self.model, cue, self.forced, self.corridor_length) for cue in (0, 1)])
            )
            self.model.policy.set_training_mode(False)
        return True


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--algo", default="adrqn_window32", choices=[a for a in suite.ALGOS if suite.ALGOS[a].model_class])
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--timesteps", type=int, default=50_000)
    parser.add_argument("--every", type=int, default=2_500)
    parser.add_argument("--forced-corridor", action="store_true", help="train and probe without the walk")
    parser.add_argument(
        "--corridor-length",
        type=int,
        default=CORRIDOR,
        help=f"steps between the cue and the junction (TMaze-v0's {CORRIDOR} by default; the model is built for TMaze-v0)",
    )
    parser.add_argument(
        "--forget-bias",
        type=float,
        default=None,
        help="set the LSTMs' forget-gate biases (b_ih + b_hh) to this before training",
    )
    args = parser.parse_args()
    th.set_num_threads(1)
    model, _, _ = suite.build(args.algo, "TMaze-v0", args.seed)
    if args.forget_bias is not None:
        with th.no_grad():
            for net in (model.q_net, model.q_net_target):
                for lstm in net._lstms():
                    hidden = lstm.hidden_size
                    for name, param in lstm.named_parameters():
                        if name.startswith("bias_"):  # gates i, f, g, o: the forget gate is the second quarter
                            param[hidden : 2 * hidden] = args.forget_bias if name.startswith("bias_ih") else 0.0
    if args.corridor_length < 1:
        parser.error(f"--corridor-length must be >= 1, got {args.corridor_length}")
    if args.forced_corridor or args.corridor_length != CORRIDOR:
        model.set_env(make_vec_env(lambda: make_maze(args.forced_corridor, args.corridor_length), seed=args.seed))
    callback = Probe(args.every, args.forced_corridor, args.corridor_length)
    start = time.perf_counter()
    model.learn(args.timesteps, callback=callback)
    maze = ("forced corridor" if args.forced_corridor else "TMaze") + f" of {args.corridor_length} steps"
    print(f"# {args.algo} on {maze}, seed {args.seed}, {model.num_timesteps} steps in {time.perf_counter() - start:.0f} s")
    print("| steps | cue | corridor gap (min) | junction gap | Q(cued arm) | greedy episode |")
    print("|---|---|---|---|---|---|")
    for steps, probes in callback.rows:
        for cue, p in zip(("up", "down"), probes, strict=True):
            print(f"| {steps} | {cue} | {p['corridor']:+.3f} | {p['junction']:+.3f} | {p['q_cued']:.3f} | {p['outcome']} |")
    late = [p["outcome"] for steps, probes in callback.rows if steps > model.num_timesteps // 2 for p in probes]
    if late:
        print(
            f"# greedy episodes in the second half: {late.count('ok')} right, {late.count('wrong')} wrong, {late.count('wait')} waiting"
        )


if __name__ == "__main__":
    main()
