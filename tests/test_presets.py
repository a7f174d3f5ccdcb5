"""The packaged presets are the reference implementations' settings, value by value.

The tables below are read off the reference files: the official VariBAD code at commit 57e1795
(``config/pointrobot/args_pointrobot_{varibad,rl2}.py``, ``config/mujoco/args_{cheetah_vel,cheetah_dir,ant_dir}_
{varibad,rl2}.py``) and pytorch-maml-rl at commit 21d4ba1 (``configs/maml/*.yaml``). The reference's names are kept in
the keys' comments. ``docs/reference.md`` lists what differs on purpose (MAML's batch sizes, the paper's budgets).
"""

from __future__ import annotations

from typing import Any

import pytest
import torch

from sb3_meta import MAML, RL2, VariBAD
from sb3_meta.common.presets import load_zoo_hyperparams, parse_policy_kwargs, preset

NAV, SPARSE = "sb3_meta/PointNav-v0", "sb3_meta/SparsePointNav-v0"
CHEETAH_VEL, CHEETAH_DIR, ANT_DIR = "sb3_meta/HalfCheetahVel-v0", "sb3_meta/HalfCheetahDir-v0", "sb3_meta/AntDir-v1"

#: Shared by RL² and VariBAD in every reference config.
PPO = {
    "n_envs": 16,  # num_processes
    "learning_rate": 7e-4,  # lr_policy
    "gae_lambda": 0.9,  # policy_tau
    "max_grad_norm": 0.5,  # policy_max_grad_norm
    "vf_coef": 0.5,  # policy_value_loss_coef
    "value_loss": "huber",  # ppo_use_huberloss
    "normalize_reward": True,  # norm_rew_for_policy
    "bootstrap_time_limits": True,  # use_proper_time_limits
}
#: The reference's pointrobot clips the action itself (point_robot.py), so SB3's clipping before the env changes only
#: the previous action the agent observes; its MuJoCo envs take the Gaussian's samples as drawn
#: (norm_actions_post_sampling False), which the control cost charges whole.
POINTROBOT = {"gamma": 0.99, "ent_coef": 1e-3, "episodes_per_trial": 3, "clip_actions": True}
MUJOCO = {"gamma": 0.97, "ent_coef": 1e-2, "episodes_per_trial": 2, "clip_actions": False}  # max_rollouts_per_task

VARIBAD_MUJOCO = {
    **PPO,
    **MUJOCO,
    "vae_learning_rate": 1e-3,  # lr_vae
    "vae_buffer_size": 10_000,  # size_vae_buffer
    "vae_batch_trials": 10,  # vae_batch_num_trajs
    "vae_updates": 1,  # num_vae_updates
    "vae_precollect_frames": 5000,  # precollect_len
    "kl_weight": 0.1,
    "elbo_terms": 50,  # vae_subsample_elbos
    "decode_steps": 50,  # vae_subsample_decodes
    "vae_bptt_steps": 50,  # tbptt_stepsize
    "vae_max_grad_norm": 1.0,  # encoder_max_grad_norm, decoder_max_grad_norm
    "net_arch": [128, 128],  # policy_layers
    "reward_decoder_prev_obs": True,  # input_prev_state
    "reward_decoder_action": True,  # input_action
}
VARIBAD_REFERENCE: dict[str, dict[str, Any]] = {
    # args_pointrobot_varibad.py, for both navigation envs.
    NAV: {
        **PPO,
        **POINTROBOT,
        "n_steps": 200,  # policy_num_steps
        "n_minibatches": 8,  # ppo_num_minibatch
        "n_epochs": 2,  # ppo_num_epochs
        "clip_range": 0.1,  # ppo_clip_param, which also clips the value
        "vae_learning_rate": 1e-3,
        "vae_buffer_size": 10_000,
        "vae_batch_trials": 15,
        "vae_updates": 3,
        "vae_precollect_frames": 5000,
        "kl_weight": 1.0,
        "elbo_terms": None,
        "decode_steps": None,
        "vae_bptt_steps": None,
        "vae_max_grad_norm": None,
        "net_arch": [128, 128, 128],
        "reward_decoder_prev_obs": False,
        "reward_decoder_action": False,
        "tanh_action_mean": False,  # norm_actions_pre_sampling
    },
    CHEETAH_VEL: {**VARIBAD_MUJOCO, "n_steps": 400, "n_minibatches": 8, "n_epochs": 2, "clip_range": 0.1},
    CHEETAH_DIR: {
        **VARIBAD_MUJOCO,
        "n_steps": 800,
        "n_minibatches": 4,
        "n_epochs": 16,
        "clip_range": 0.1,
        "tanh_action_mean": True,
    },
    ANT_DIR: {**VARIBAD_MUJOCO, "n_steps": 200, "n_minibatches": 1, "n_epochs": 2, "clip_range": 0.1},
}
VARIBAD_REFERENCE[SPARSE] = VARIBAD_REFERENCE[NAV]
#: Where a VariBAD preset differs from the reference on purpose (docs/guide/reference.md, deliberate differences): on
#: ant, 4 minibatches per epoch and the actions clipped before the env, with which it walks where the reference's one
#: minibatch, or its samples sent as drawn, left it standing for 5e6 frames.
VARIBAD_DELIBERATE: dict[str, dict[str, Any]] = {ANT_DIR: {"n_minibatches": 4, "clip_actions": True}}

RL2_REFERENCE: dict[str, dict[str, Any]] = {
    NAV: {**PPO, **POINTROBOT, "n_steps": 600, "n_minibatches": 8, "n_epochs": 2, "clip_range": 0.1},
    CHEETAH_VEL: {**PPO, **MUJOCO, "n_steps": 800, "n_minibatches": 4, "n_epochs": 2, "clip_range": 0.1},
    CHEETAH_DIR: {**PPO, **MUJOCO, "n_steps": 200, "n_minibatches": 4, "n_epochs": 2, "clip_range": 0.1},
    ANT_DIR: {**PPO, **MUJOCO, "n_steps": 200, "n_minibatches": 4, "n_epochs": 2, "clip_range": 0.05},
}
RL2_REFERENCE[SPARSE] = RL2_REFERENCE[NAV]
#: Every RL² config: GRU 128 (encoder_gru_hidden_size) on embeddings 32/16/16, a latent layer of 128 (latent_dim, with
#: add_nonlinearity_to_latent), policy MLP 128 (policy_layers).
RL2_ARCHITECTURE = {"hidden_size": 128, "latent_dim": 128, "net_arch": [128], "rnn_type": "gru"}

MAML_REFERENCE = {
    "gamma": 0.99,
    "gae_lambda": 1.0,  # gae-lambda
    "first_order": False,
    "fast_lr": 0.1,  # fast-lr
    "num_inner_steps": 1,  # num-steps
    "target_kl": 1e-2,  # max-kl
    "cg_max_steps": 10,  # cg-iters
    "cg_damping": 1e-5,
    "line_search_max_iter": 15,  # ls-max-steps
    "line_search_shrinking_factor": 0.8,  # ls-backtrack-ratio
    "net_arch": [64, 64],  # hidden-sizes, nonlinearity tanh
    # The paper's appendix A instead of the reference's 20 x 20 (navigation) and 40 x 20 (MuJoCo).
    "meta_batch_size": 10,
    "fast_batch_size": 10,
}
#: env-kwargs normalization_scale: 10 in every MuJoCo config, none for navigation.
MAML_ACTION_SCALE = {NAV: 1.0, SPARSE: 1.0, CHEETAH_VEL: 10.0, CHEETAH_DIR: 10.0, ANT_DIR: 10.0}


def _ppo_values(model: RL2 | VariBAD) -> dict[str, Any]:
    policy = model.policy
    values = {
        "n_envs": model.n_envs,
        "n_steps": model.n_steps,
        "n_minibatches": model.n_steps * model.n_envs // model.batch_size,
        "n_epochs": model.n_epochs,
        "clip_range": model.clip_range(1.0),
        "learning_rate": model.learning_rate,
        "gamma": model.gamma,
        "gae_lambda": model.gae_lambda,
        "ent_coef": model.ent_coef,
        "max_grad_norm": model.max_grad_norm,
        "vf_coef": model.vf_coef,
        "value_loss": model.value_loss,
        "normalize_reward": model.reward_scaler is not None,
        "bootstrap_time_limits": model.bootstrap_time_limits,
        "clip_actions": model.clip_actions,
        "episodes_per_trial": model.meta_env["episodes_per_trial"],
        "tanh_action_mean": policy.tanh_action_mean,
    }
    assert model.clip_range_vf(1.0) == values["clip_range"]  # the reference clips the value by the PPO clip range
    return values


@pytest.mark.parametrize("env_id", list(VARIBAD_REFERENCE))
def test_varibad_presets_are_the_reference(env_id):
    model = VariBAD.from_preset(env_id)
    vae = model.vae
    values = {
        **_ppo_values(model),
        **{key: getattr(model, key) for key in VARIBAD_MUJOCO if hasattr(model, key)},
        "net_arch": model.policy.net_arch["pi"],
        "reward_decoder_prev_obs": vae.reward_decoder.input_prev_obs,
        "reward_decoder_action": vae.reward_decoder.input_action,
    }
    assert model.policy.net_arch["vf"] == model.policy.net_arch["pi"]
    expected = {**VARIBAD_REFERENCE[env_id], **VARIBAD_DELIBERATE.get(env_id, {})}
    assert {key: values[key] for key in expected} == expected
    # Every config: latent 5, encoder GRU 128 on embeddings 32 (state), 16 (action), 16 (reward), reward decoder
    # 64, 32; state and latent normalised and embedded (64 each) before the policy.
    encoder = vae.encoder
    assert (encoder.latent_dim, encoder.hidden_size) == (5, 128)
    assert [layer[0].out_features for layer in (encoder.state_embedding, encoder.action_embedding)] == [32, 16]
    assert encoder.reward_embedding[0].out_features == 16
    assert model.policy.obs_embedding_dim == model.policy.latent_embedding_dim == 64
    assert model.policy.normalize_obs and model.policy.normalize_latent
    assert model.policy.init == "normc"  # policy_initialisation


@pytest.mark.parametrize("env_id", list(RL2_REFERENCE))
def test_rl2_presets_are_the_reference(env_id):
    model = RL2.from_preset(env_id)
    expected = RL2_REFERENCE[env_id]
    values = _ppo_values(model)
    assert {key: values[key] for key in expected} == expected
    policy = model.policy
    architecture = {
        "hidden_size": policy.hidden_size,
        "latent_dim": policy.latent_dim,
        "net_arch": policy.net_arch["pi"],
        "rnn_type": policy.rnn_type,
    }
    assert architecture == RL2_ARCHITECTURE and not values["tanh_action_mean"]
    assert policy.init == "normc"  # policy_initialisation


@pytest.mark.parametrize("env_id", list(MAML_ACTION_SCALE))
def test_maml_presets_are_the_reference(env_id):
    model = MAML.from_preset(env_id)
    values = {key: getattr(model, key) for key in MAML_REFERENCE if key != "net_arch"}
    values["net_arch"] = (
        model.policy.net_arch["pi"] if isinstance(model.policy.net_arch, dict) else model.policy.net_arch
    )
    assert values == MAML_REFERENCE
    assert model.policy.action_scale == MAML_ACTION_SCALE[env_id]
    assert model.n_envs == 100


ML1, ML10 = "sb3_meta/MetaWorldML1-v0", "sb3_meta/MetaWorldML10-v0"
#: Meta-World's presets, read off their sources (zoo_configs name them): metaworld-algorithms' RL² (rl2_ml1.py,
#: rl2_ml10.py at 37ccb24), GLiBRL's VariBAD (varibad_ml10.py at 44bfd8d) with the VariBAD reference's MuJoCo VAE, and
#: garage's MAML-TRPO (maml_trpo_metaworld_ml1_push.py, maml_trpo_metaworld_ml10.py at 2d59480). The entries' values
#: as the study and rl-zoo pass them to the constructors.
RL2_METAWORLD = {
    "gamma": 0.99,
    "gae_lambda": 0.95,
    "clip_range": 0.2,  # clip_eps
    "n_epochs": 10,  # num_epochs
    "learning_rate": 5e-4,  # OptimizerConfig(lr=5e-4)
    "max_grad_norm": 1.0,
    "ent_coef": 5e-3,  # entropy_coefficient
    "n_steps": 5000,  # rollouts_per_task 10 x 500 steps
    "sequence_length": 250,  # chunk_len
    "env_kwargs": {"episodes_per_trial": 10},
}
METAWORLD_REFERENCE: dict[tuple[str, str], dict[str, Any]] = {
    ("rl2", ML1): {**RL2_METAWORLD, "n_envs": 10, "normalize_advantage": False, "n_timesteps": 2e6},
    ("rl2", ML10): {**RL2_METAWORLD, "n_envs": 20, "n_timesteps": 2e7},
    **{
        ("varibad", env_id): {
            "n_envs": 20,  # meta_batch_size
            "clip_range": 0.1,  # clip_eps
            "n_epochs": 2,  # num_epochs
            "vae_updates": 3,  # n_vae_updates
            "n_timesteps": budget,
            "kl_weight": 0.1,
            "elbo_terms": 50,
            "decode_steps": 50,
        }
        for env_id, budget in ((ML1, 2e6), (ML10, 2e7))
    },
    **{
        ("maml", env_id): {
            "n_envs": 200,
            "meta_batch_size": 20,
            "fast_batch_size": 10,  # rollouts_per_task / episodes_per_task
            "fast_lr": 0.1,  # inner_lr
            "num_inner_steps": 1,  # num_grad_updates
            "gamma": 0.99,
            "gae_lambda": 1.0,
            "target_kl": 0.01,
            "n_timesteps": budget,
        }
        for env_id, budget in ((ML1, 2e6), (ML10, 1.5e7))
    },
}


@pytest.mark.parametrize(("algorithm", "env_id"), list(METAWORLD_REFERENCE))
def test_metaworld_presets_are_their_sources(algorithm, env_id):
    entry = preset(algorithm, env_id)
    expected = METAWORLD_REFERENCE[algorithm, env_id]
    assert {key: entry.get(key) for key in expected} == expected
    if algorithm == "rl2":
        # 20 minibatches per epoch: the number of their chunks per trial (5000 / 250).
        assert entry["n_envs"] * entry["n_steps"] // entry["batch_size"] == 20
        assert "hidden_size=256" in entry["policy_kwargs"]
    if algorithm == "varibad":
        # GLiBRL's 8 minibatches of its 20 tasks x 2 episodes; the policy is 128 x 128 (tanh, the default).
        assert entry["n_envs"] * entry["n_steps"] // entry["batch_size"] == 8
        assert "pi=[128, 128]" in entry["policy_kwargs"]
    if algorithm == "maml":
        assert "net_arch=[100, 100], activation_fn=nn.Tanh" in entry["policy_kwargs"]


def test_policy_kwargs_are_read_as_data(tmp_path):
    marker = tmp_path / "ran"
    parsed = parse_policy_kwargs("dict(net_arch=dict(pi=[64], vf=[64]), activation_fn=nn.ReLU, log_std_init=-1.0)")
    assert parsed == {"net_arch": {"pi": [64], "vf": [64]}, "activation_fn": torch.nn.ReLU, "log_std_init": -1.0}
    assert parse_policy_kwargs("{'optimizer_class': th.optim.Adam, 'sizes': (1, 2)}") == {
        "optimizer_class": torch.optim.Adam,
        "sizes": (1, 2),
    }
    for code in (f"dict(pwn=th.os.system('touch {marker}'))", "dict(a=__import__('os'))", "dict(a=nn.init.zeros_)"):
        with pytest.raises(ValueError, match="is not allowed; accepted: literals, dict"):
            parse_policy_kwargs(code)
    assert not marker.exists()
    with pytest.raises(ValueError, match="must give a dict, got list"):
        parse_policy_kwargs("[1, 2]")
    with pytest.raises(ValueError, match="not a valid expression"):
        parse_policy_kwargs("dict(a=")


def test_from_preset_checks_its_overrides_as_a_study_does():
    with pytest.raises(ValueError, match="Unknown RL2 hyper-parameter\\(s\\) n_step; accepted: "):
        RL2.from_preset("sb3_meta/PointNav-v0", n_step=8)
    with pytest.raises(ValueError, match="n_envs must be a positive integer, got 0"):
        RL2.from_preset("sb3_meta/PointNav-v0", n_envs=0)
    # Env keys build the env: two envs of trials of one episode.
    model = RL2.from_preset("sb3_meta/PointNav-v0", n_envs=2, env_kwargs={"episodes_per_trial": 1}, n_steps=100)
    assert model.n_envs == 2 and model.meta_env["episodes_per_trial"] == 1


def test_a_zoo_file_edited_since_it_was_read_is_read_again(tmp_path):
    zoo = tmp_path / "rl2.yml"
    zoo.write_text("sb3_meta/PointNav-v0:\n  n_envs: 4\n")
    entry = load_zoo_hyperparams(zoo, "sb3_meta/PointNav-v0")
    entry["n_envs"] = 99  # a copy: the next read is not changed by it
    assert load_zoo_hyperparams(zoo, "sb3_meta/PointNav-v0") == {"n_envs": 4}
    zoo.write_text("sb3_meta/PointNav-v0:\n  n_envs: 16\n")
    assert load_zoo_hyperparams(zoo, "sb3_meta/PointNav-v0") == {"n_envs": 16}
