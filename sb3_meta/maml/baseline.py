"""The linear feature baseline of MAML (Duan et al. 2016, as used by pytorch-maml-rl), refit on every episode batch."""

from __future__ import annotations

import torch as th


class LinearFeatureBaseline:
    """
    A ridge regression of the discounted return on per-step features ``[o, o^2, t/100, (t/100)^2, (t/100)^3, 1]``,
    fit separately for each task of a batch (all tasks in one batched solve).

    :param reg_coeff: ridge coefficient (1e-5, as pytorch-maml-rl); multiplied by 10, up to 5 times, while the
        regularised normal equations are not positive definite
    :param time_scale: the step index is divided by this in the features (100, as pytorch-maml-rl)
    """

    max_reg_increases = 5

    def __init__(self, reg_coeff: float = 1e-5, time_scale: float = 100.0) -> None:
        if not reg_coeff > 0:
            raise ValueError(f"reg_coeff must be positive, got {reg_coeff!r}")
        self.reg_coeff = reg_coeff
        self.time_scale = time_scale
        self.weights: th.Tensor | None = None

    def features(self, observations: th.Tensor, mask: th.Tensor) -> th.Tensor:
        """
        :param observations: ``(n_tasks, n_steps, n_episodes, obs_dim)``
        :param mask: ``(n_tasks, n_steps, n_episodes)``, 1 on the steps of an episode, 0 after its end
        :return: features ``(n_tasks, n_steps, n_episodes, 2 * obs_dim + 4)``, zero on masked-out steps
        """
        ones = mask.unsqueeze(-1).to(th.float64)
        obs = observations.to(th.float64) * ones
        time_step = (
            th.arange(obs.shape[1], dtype=th.float64, device=obs.device).view(1, -1, 1, 1) * ones / self.time_scale
        )
        return th.cat([obs, obs * obs, time_step, time_step**2, time_step**3, ones], dim=-1)

    def fit(self, observations: th.Tensor, returns: th.Tensor, mask: th.Tensor) -> LinearFeatureBaseline:
        """
        Fit one weight vector per task to the returns of that task's valid steps.

        :param observations: ``(n_tasks, n_steps, n_episodes, obs_dim)``
        :param returns: discounted returns ``(n_tasks, n_steps, n_episodes)``
        :param mask: as for ``features``
        :return: self
        """
        features = self.features(observations, mask).flatten(1, 2)  # (n_tasks, n_samples, n_features)
        targets = (returns.to(th.float64) * mask).flatten(1, 2).unsqueeze(-1)
        gram = features.transpose(1, 2) @ features
        moment = features.transpose(1, 2) @ targets
        identity = th.eye(gram.shape[-1], dtype=th.float64, device=gram.device)
        reg_coeff = self.reg_coeff
        for _ in range(self.max_reg_increases + 1):
            cholesky, info = th.linalg.cholesky_ex(gram + reg_coeff * identity)
            if not info.any():
                break
            reg_coeff *= 10.0
        else:
            raise RuntimeError(
                f"The baseline's normal equations stay singular up to ridge coefficient {reg_coeff / 10:g}: "
                "are the observations finite?"
            )
        self.weights = th.cholesky_solve(moment, cholesky).squeeze(-1)  # (n_tasks, n_features)
        return self

    def predict(self, observations: th.Tensor, mask: th.Tensor) -> th.Tensor:
        """
        :param observations: ``(n_tasks, n_steps, n_episodes, obs_dim)``, the tasks the baseline was fit on
        :param mask: as for ``features``
        :return: the baseline values ``(n_tasks, n_steps, n_episodes)`` (float64), zero on masked-out steps
        """
        if self.weights is None:
            raise RuntimeError("LinearFeatureBaseline.predict() needs fit() first")
        return th.einsum("thef,tf->the", self.features(observations, mask), self.weights)
