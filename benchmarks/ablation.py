"""Ablation of the R2D2-style options: ADRQN as in the paper (every option off, whatever the defaults of today switch
on), each option switched on alone, and all of them together ("R2D2-style"), several seeds each, on a flickering
POMDP. Writes a section of docs/results.md.

    python benchmarks/ablation.py --env CartPole-v1 --timesteps 50000 --seeds 0 1 2
    python benchmarks/ablation.py --env MinAtar/Breakout-v1 --timesteps 30000 --seeds 0 1 2

Runs already finished under ``--output`` (same env, option, seed and steps) are reused, so an interrupted study
continues where it stopped. With ``--configs`` naming some options only, those rows are rerun and the other rows of
the table already in docs/results.md are kept (for options whose code did not change), and the text says which.
"""

import argparse
import json
import os
import re
import time
from pathlib import Path

import numpy as np
from _report import read_section, table_rows, write_section  # benchmarks/ is on sys.path when run as a script

from sb3_adrqn import paper_hyperparameters
from sb3_adrqn.suite import Job, run_jobs

ROOT = Path(__file__).resolve().parent.parent
RESULTS = ROOT / "docs" / "results.md"

#: The options that the table switches, as the paper has them (all off: one-step targets, zero-state uniform windows,
#: no value rescaling...), on top of the ``sb3-adrqn train`` defaults for the env, which switch some of them on.
OPTIONS_OFF: dict = {
    **{
        key: paper_hyperparameters(1)[key]
        for key in ("double_q", "value_rescaling", "n_steps", "burn_in", "stored_state", "prioritized")
    },
    "policy_kwargs": {"dueling": False},
}
#: The options switched on together in the last row.
R2D2_STYLE: dict = {
    "double_q": True,
    "value_rescaling": True,
    "policy_kwargs": {"dueling": True},
    "n_steps": 3,
    "burn_in": 5,
    "stored_state": True,
    "prioritized": True,
}


def _options(**switched_on) -> dict:
    return {
        **OPTIONS_OFF,
        **switched_on,
        "policy_kwargs": {**OPTIONS_OFF["policy_kwargs"], **switched_on.get("policy_kwargs", {})},
    }


#: name -> (ADRQN keyword overrides on top of the ``sb3-adrqn train`` defaults, feed the previous reward)
CONFIGS: dict[str, tuple[dict, bool]] = {
    "paper": (_options(), False),
    "double_q": (_options(double_q=True), False),
    "dueling": (_options(policy_kwargs={"dueling": True}), False),
    "value_rescaling": (_options(value_rescaling=True), False),
    "n_steps=3": (_options(n_steps=3), False),
    "burn_in=5": (_options(burn_in=5), False),
    "stored_state": (_options(stored_state=True), False),
    "prioritized": (_options(prioritized=True), False),
    "prev_reward": (_options(), True),
    "R2D2-style": (_options(**R2D2_STYLE), True),
}


def run_one(job):
    import torch as th

    th.set_num_threads(1)
    from sb3_adrqn.experiments import run_name, train

    name, env, seed, timesteps, flicker, episodes, out = job
    done = Path(out) / run_name("adrqn", env, flicker, seed) / "results.json"  # written by train()
    if done.exists():
        cached = json.loads(done.read_text())
        if cached["timesteps"] == timesteps and cached["eval_episodes"] == episodes:
            return {**cached, "config": name}
    hyperparams, prev_reward = CONFIGS[name]
    result = train(
        algo="adrqn",
        env=env,
        flicker=flicker,
        timesteps=timesteps,
        seed=seed,
        eval_episodes=episodes,
        output=out,
        progress_bar=False,
        device="cpu",
        hyperparams=hyperparams,
        prev_reward=prev_reward,
    )
    return {**result, "config": name}


def main():
    parser = argparse.ArgumentParser()
    parser.add_argument("--env", default="CartPole-v1")
    parser.add_argument("--timesteps", type=int, default=50_000)
    parser.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2])
    parser.add_argument("--configs", nargs="+", default=list(CONFIGS), choices=list(CONFIGS))
    parser.add_argument("--flicker", type=float, default=0.5)
    parser.add_argument("--episodes", type=int, default=20, help="greedy test episodes per run")
    parser.add_argument("--workers", type=int, default=2, help="runs in parallel on the local Ray")
    parser.add_argument("--address", default=None, help="Ray cluster address (default: a local Ray with --workers CPUs)")
    parser.add_argument("--output", default="/tmp/sb3_adrqn_ablation")
    parser.add_argument("--no-write", action="store_true")
    args = parser.parse_args()

    tag = args.env.replace("/", "-")
    section_id = f"ablation-{tag}"
    cmd = (
        f"python benchmarks/ablation.py --env {args.env} --timesteps {args.timesteps} --seeds "
        + " ".join(map(str, args.seeds))
        + f" --flicker {args.flicker:g} --episodes {args.episodes}"
    )
    # Rows of options not rerun now come from the table already written, which must have the same settings.
    kept: dict[str, str] = {}
    if set(args.configs) != set(CONFIGS) and not args.no_write:  # --no-write prints the rerun rows only
        previous = read_section(RESULTS, section_id)
        if previous is not None:
            made_by = re.search(r"python benchmarks/ablation\.py[^\n]*", previous)
            if made_by is None or made_by.group(0).split(" --configs")[0] != cmd:
                raise SystemExit(
                    f"The {section_id} table in {RESULTS} was made with other settings "
                    f"({made_by.group(0) if made_by else 'unknown'}); rerun every option with {cmd}"
                )
            if "the paper's options (`paper`:" not in previous:
                raise SystemExit(
                    f"The {section_id} table in {RESULTS} was made before the paper's options were set explicitly "
                    f"(on top of the train defaults of its date); rerun every option with {cmd}"
                )
            kept = {name: row for name, row in table_rows(previous).items() if name in CONFIGS and name not in args.configs}
    start = time.time()
    jobs = [
        (
            name,
            args.env,
            seed,
            args.timesteps,
            args.flicker,
            args.episodes,
            str(Path(args.output) / tag / name.replace("=", "")),
        )
        for name in args.configs
        for seed in args.seeds
    ]
    results = run_jobs(
        [Job(run_one, {"job": job}, name=f"{job[0]}/seed{job[2]}") for job in jobs], workers=args.workers, address=args.address
    ).results
    minutes = (time.time() - start) / 60

    by_name = {name: [r for r in results if r["config"] == name] for name in args.configs}

    def kept_mean(row: str) -> float:
        return float(row.split("|")[3].split("±")[0])

    if "paper" in by_name:
        base = float(np.mean([r["mean_reward"] for r in by_name["paper"]]))
    elif "paper" in kept:
        base = kept_mean(kept["paper"])
    else:
        base = None
    lines = [
        "| option | per-seed test score | mean ± std over seeds | Δ mean vs paper | train min / run |",
        "|---|---|---|---|---|",
    ]
    for name in CONFIGS:
        if name in kept:  # its Δ against the paper mean of this table
            cells = kept[name].split("|")
            if base is not None and name != "paper":
                delta_kept = kept_mean(kept[name]) - base
                cells[4] = f" {delta_kept if abs(delta_kept) >= 0.05 else 0.0:+.1f} "
            lines.append("|".join(cells))
            continue
        if name not in by_name:
            continue
        runs = by_name[name]
        scores = np.array([r["mean_reward"] for r in runs])
        delta = "" if base is None or name == "paper" else f"{scores.mean() - base:+.1f}"
        lines.append(
            f"| {name} | " + ", ".join(f"{s:.1f}" for s in scores) + f" | {scores.mean():.1f} ± {scores.std():.1f} "
            f"| {delta} | {np.mean([r['train_seconds'] for r in runs]) / 60:.1f} |"
        )
    if kept:
        cmd += " --configs " + " ".join(args.configs)
    rerun = (
        f" This invocation reran {', '.join(f'`{name}`' for name in args.configs)}; the other rows are kept from "
        "the earlier full run of this table."
        if kept
        else ""
    )
    section = (
        f"<!-- {section_id} -->\n## Ablation on {args.env}, flicker {args.flicker:g}: the R2D2-style options\n\n"
        f"ADRQN with the `sb3-adrqn train` defaults for this env ({args.timesteps} steps, seeds {args.seeds}) and the "
        "paper's options (`paper`: "
        + ", ".join(f"{key}={value}" for key, value in OPTIONS_OFF.items() if key != "policy_kwargs")
        + ", no dueling head, no previous reward), each option switched on alone, and all of them together "
        "(`R2D2-style`: double_q, dueling, value_rescaling, n_steps=3, burn_in=5, stored_state, prioritized, "
        "prev_reward). Score: mean of "
        f"{args.episodes} greedy test episodes on separately seeded envs, per seed. {args.workers} runs in parallel on "
        f"{os.cpu_count()} CPU cores, one torch thread each; {sum(r['train_seconds'] for r in results) / 60:.0f} training "
        f"minutes in all ({minutes:.0f} minutes of wall time for this invocation, which reuses finished runs). "
        f"Date: {time.strftime('%Y-%m-%d')}.{rerun}\n\n"
        f"Command:\n\n```bash\n{cmd}\n```\n\n" + "\n".join(lines) + f"\n<!-- /{section_id} -->\n"
    )
    print(section)
    if not args.no_write:
        write_section(RESULTS, section_id, section, "Results")


if __name__ == "__main__":
    main()
