# Writes a metrics.csv (the columns `cargo xtask screens` reads) from the log.jsonl that drive.py
# writes: python3 to_metrics.py RUN_DIR. HTRPO's episode rewards are offset by the episode length
# (its monitor adds max_steps); they are written back on the env's -1/0 scale. Its KL is its own
# estimate (docs/experiments.md, eighth screens), not the crate's approximate KL.
import collections, json, sys

run = sys.argv[1]
rows = collections.defaultdict(dict)
for line in open(f"{run}/log.jsonl"):
    e = json.loads(line)
    rows[e["step"]][e["k"]] = e["v"]
    rows[e["step"]]["wall"] = e["wall"]
cols = ["iteration", "timesteps", "mean_return", "success_rate", "eval_success_rate", "eval_mean_return",
        "policy_loss", "value_loss", "entropy", "approx_kl", "clip_fraction", "explained_variance",
        "skipped_updates", "dropped_log_ratio", "dual_clipped", "log_ratio_clamped", "wall_s"]
with open(f"{run}/metrics.csv", "w") as f:
    f.write(",".join(cols) + "\n")
    it = 0
    for step in sorted(s for s in rows if s > 0):
        r = rows[step]
        it += 1
        def g(k, off=0.0):
            return "" if k not in r else repr(r[k] - off)
        f.write(",".join([str(it), str(step), g("episode_reward/train", 50.0), g("success_rate/train"),
                          g("success_rate/eval"), g("episode_reward/eval", 50.0), "", g("value_loss/train"),
                          g("policy_ent/train"), g("mean_kl/train"), "", g("explained_var/train"),
                          "0", "0", "0", "0", repr(r["wall"])]) + "\n")
