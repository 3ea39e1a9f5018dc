# Diagnostic driver, not part of the crate: runs HTRPO's public code (HTRPOCODES/HTRPO-v2) on
# gymnasium-robotics' Fetch*-v4 (the envs that hippo-rl's Fetch tasks reproduce), each episode ended
# at its first success as HTRPO's monitor ends it, one env, on the CPU.
#
# Setup (a fresh virtualenv): pip install torch "numpy<2" mujoco==3.17.0 gymnasium-robotics==1.4.2;
# a checkout of HTRPO-v2 with its agents/__init__.py emptied (it imports every agent, and their
# dependencies); run from that checkout with `python -O` (mujoco's Python enums fail the `in` asserts
# of gymnasium-robotics' joint helpers under this numpy; -O skips asserts):
#   python -O drive.py --env FetchReach-v4 --cfg HTRPO_FetchReachv1 --hidden 64,64 --goals 16 \
#       --steps 102400 --seed 1 --out RUN_DIR
# `--set key=JSON` overrides one entry of the HTRPO config (e.g. --set using_her_reward=true).
# Writes RUN_DIR/log.jsonl; to_metrics.py turns it into a metrics.csv.
import sys, types, json, time, argparse
import numpy as np, gymnasium, gymnasium_robotics
gymnasium.register_envs(gymnasium_robotics)
gym = types.ModuleType('gym'); gym.spaces = gymnasium.spaces; gym.__version__ = '0.10.5'
core = types.ModuleType('gym.core'); core.Wrapper = object; gym.core = core
sys.modules['gym'] = gym; sys.modules['gym.spaces'] = gymnasium.spaces; sys.modules['gym.core'] = core
import torch
torch.set_default_dtype(torch.float32)
from agents.HTRPO import HTRPO_Gaussian, run_htrpo_train
from utils.vecenv import space_dim
import importlib

class VecFetch:
    """One env in HTRPO's vec-env protocol; an episode ends at its first success (HTRPO's Monitor)."""
    def __init__(self, name, seed):
        self.env = gymnasium.make(name)
        self.u = self.env.unwrapped
        self.num_envs = 1
        self.max_episode_steps = 50
        self.observation_space = self.env.observation_space
        self.action_space = self.env.action_space
        self.seed = seed; self.first = True
    def compute_reward(self, ag, g, info):
        return self.u.compute_reward(ag, g, info)
    def _batch(self, o):
        return {k: np.asarray(v, dtype=np.float32)[None].copy() for k, v in o.items()}
    def _reset1(self):
        o, _ = self.env.reset(seed=self.seed if self.first else None); self.first = False
        self.rews = []; self.t = 0
        return o
    def reset(self):
        return self._batch(self._reset1())
    def step(self, actions):
        a = np.clip(np.asarray(actions)[0], -1, 1)
        o, r, term, trunc, info = self.env.step(a)
        self.rews.append(r); self.t += 1
        succ = bool(info.get('is_success', 0.0))
        done = succ or term or trunc or self.t >= self.max_episode_steps
        inf = {'is_success': float(succ)}
        if done:
            inf['episode'] = {'r': float(sum(self.rews)), 'l': self.t}
            inf['new_obs'] = {k: np.asarray(v, dtype=np.float32) for k, v in self._reset1().items()}
        return self._batch(o), np.array([r], dtype=np.float32), np.array([done]), [inf]

class Log:
    def __init__(self, path): self.f = open(path, 'w'); self.t0 = time.time()
    def add_scalar(self, k, v, step):
        self.f.write(json.dumps({'k': k, 'v': float(v), 'step': int(step), 'wall': round(time.time() - self.t0, 1)}) + '\n'); self.f.flush()
    def close(self): self.f.close()

p = argparse.ArgumentParser()
p.add_argument('--env', default='FetchReach-v4'); p.add_argument('--cfg', default='HTRPO_FetchReachv1')
p.add_argument('--steps', type=int, default=100000); p.add_argument('--seed', type=int, default=1)
p.add_argument('--hidden', default=None); p.add_argument('--goals', type=int, default=None)
p.add_argument('--steps-per-iter', type=int, default=None); p.add_argument('--out', required=True)
p.add_argument('--set', action='append', default=[]); p.add_argument('--eval-interval', type=int, default=None); p.add_argument('--num-evals', type=int, default=50)
a = p.parse_args()
np.random.seed(a.seed); torch.manual_seed(a.seed); import random; random.seed(a.seed)
torch.set_num_threads(1)
env = VecFetch(a.env, a.seed)
configs = {'norm_ob': True, 'norm_rw': True}
configs.update(importlib.import_module('configs.' + a.cfg).HTRPOconfig)
if a.hidden: configs['hidden_layers'] = configs['hidden_layers_v'] = [int(x) for x in a.hidden.split(',')]
if a.goals: configs['sampled_goal_num'] = a.goals
if a.steps_per_iter: configs['steps_per_iter'] = configs['memory_size'] = a.steps_per_iter
for kv in a.set:
    k, v = kv.split('=', 1); configs[k] = json.loads(v)
configs['n_states'] = space_dim(env.observation_space)
configs['n_action_dims'] = env.action_space.shape[0]
configs['dicrete_action'] = False
configs['reward_type'] = 'sparse'
configs['goal_space'] = env.observation_space.spaces['desired_goal']
configs['env'] = env
od = env.reset(); del od['observation']; configs['other_data'] = od
agent = HTRPO_Gaussian(configs)
import os
os.makedirs(a.out, exist_ok=True); os.chdir(a.out); os.makedirs('output/models/HTRPO', exist_ok=True)
args = types.SimpleNamespace(eval_interval=a.eval_interval or configs['steps_per_iter'] * 2, num_evals=a.num_evals,
                             render=False, notearlyend=True)
run_htrpo_train(env, agent, a.steps, Log('log.jsonl'), args)
