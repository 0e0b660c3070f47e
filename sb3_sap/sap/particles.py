"""The action particle set of SAP: the learnable Gaussians that take the place of an actor."""

import math

import torch as th
from stable_baselines3.common.utils import polyak_update
from torch import nn

# The DPP re-draw: the authors' RBF bandwidth and jitter on the kernel diagonal, and the uniform candidates per re-drawn
# particle (the authors draw 10,000 candidates in all).
DPP_BANDWIDTH = 0.1
DPP_JITTER = 0.01
DPP_CANDIDATES_PER_PARTICLE = 10
# A projected mean lies on the surface up to rounding: this much below the bound still counts as on it.
ON_BOUND_TOLERANCE = 1e-5
# d_min="auto" keeps this expected number of other means within d_min of a mean drawn uniformly in [-1, 1]^D: the
# number that d_min = 0.95 gives for N = 8 in 6 dimensions, the value tuned on HalfCheetah-v4.
AUTO_D_MIN_NEIGHBOURS = 7 * math.pi**3 / 6 * 0.95**6 / 2**6


def auto_d_min(n_particles: int, action_dim: int, neighbours: float = AUTO_D_MIN_NEIGHBOURS) -> float:
    """
    :return: the radius ``d`` within which, for N means drawn uniformly in ``[-1, 1]^D``, a mean has on average
        ``neighbours`` others (the box's edges aside): ``(N - 1) * V_D(d) / 2^D = neighbours``, with ``V_D`` the volume
        of a ball; 0 for a single particle, which has no pair
    """
    if n_particles < 2:
        return 0.0
    unit_ball = math.pi ** (action_dim / 2) / math.gamma(action_dim / 2 + 1)
    return (neighbours * 2**action_dim / ((n_particles - 1) * unit_ball)) ** (1 / action_dim)


def project_to_box(means: th.Tensor, bound: float = 1.0) -> th.Tensor:
    """:return: the means ``(N, D)`` brought back inside ``[-bound, bound]^D`` as in section IV-C: a mean whose
    infinity norm exceeds the bound is rescaled along its own direction, unlike a clip"""
    inf_norm = means.abs().amax(dim=-1, keepdim=True)
    # A zero row gives an infinite ratio, which the clamp turns back into 1.
    return means * th.clamp(bound / inf_norm, max=1.0)


def sequential_resample(means: th.Tensor, candidates: th.Tensor, d_min: float) -> tuple[th.Tensor, th.Tensor]:
    """
    Eq. 9 with the authors' sweep: visited in order, a mean ``(N, D)`` closer than ``d_min`` (Euclidean, as the paper
    states) to any other of the current set is replaced by its candidate ``(N, D)``, and compared at its new place
    afterwards, so of a close pair only one is moved.

    :return: the new means and the boolean mask of the resampled particles
    """
    means = means.clone()
    n_particles = means.shape[0]
    threshold = d_min**2
    resampled = th.zeros(n_particles, dtype=th.bool, device=means.device)
    not_self = ~th.eye(n_particles, dtype=th.bool, device=means.device)
    # A loop over particles with tensor ops only: it never waits on the device, and N is small.
    for i in range(n_particles):
        sq_dist = (means - means[i]).square().sum(dim=-1)
        crowded = ((sq_dist < threshold) & not_self[i]).any()
        means[i] = th.where(crowded, candidates[i], means[i])
        resampled[i] = crowded
    return means, resampled


def crowded_mask(means: th.Tensor, d_min: float) -> th.Tensor:
    """:return: the mask of the particles ``(N, D)`` that a DPP re-draw drops: visited in order, those closer than
    ``d_min`` to another particle that is still kept"""
    close = th.cdist(means, means).lt(d_min)
    close.fill_diagonal_(False)
    dropped = th.zeros(means.shape[0], dtype=th.bool, device=means.device)
    for i in range(means.shape[0]):
        dropped[i] = (close[i] & ~dropped).any()
    return dropped


def rbf_kernel(x: th.Tensor, y: th.Tensor, bandwidth: float) -> th.Tensor:
    """:return: ``exp(-|x_i - y_j|^2 / bandwidth^2)`` for all pairs"""
    return th.exp(-th.cdist(x, y).square() / bandwidth**2)


def dpp_select(kept: th.Tensor, candidates: th.Tensor, k: int, bandwidth: float = DPP_BANDWIDTH) -> th.Tensor:
    """
    Greedy DPP: pick ``k`` of the candidates ``(C, D)`` one at a time, each maximising the determinant of the RBF
    kernel matrix (``DPP_JITTER`` on its diagonal) of the ``kept`` means ``(M, D)`` and those picked so far. By the Schur
    complement, ``det([[K, b], [b^T, c]]) = det(K) (c - b^T K^-1 b)``: the best candidate has the largest
    ``c - b^T K^-1 b``, and no determinant is formed.

    :return: the indices of the picked candidates, in the order they were picked
    """
    chosen = kept
    available = th.ones(candidates.shape[0], dtype=th.bool, device=candidates.device)
    picked = []
    for _ in range(k):
        if chosen.shape[0] == 0:
            gain = th.full((candidates.shape[0],), 1.0 + DPP_JITTER, device=candidates.device)
        else:
            gram = rbf_kernel(chosen, chosen, bandwidth)
            gram = gram + DPP_JITTER * th.eye(chosen.shape[0], device=chosen.device)
            cross = rbf_kernel(chosen, candidates, bandwidth)
            gain = 1.0 + DPP_JITTER - (cross * th.linalg.solve(gram, cross)).sum(dim=0)
        gain = gain.masked_fill(~available, -th.inf)
        index = int(gain.argmax())
        picked.append(index)
        available[index] = False
        chosen = th.cat([chosen, candidates[index : index + 1]])
    return th.tensor(picked, dtype=th.long, device=candidates.device)


class ActionParticles(nn.Module):
    """
    N Gaussian action particles in SB3's scaled action space ``[-1, 1]^D``, with the target copies that the authors'
    code keeps for the soft Bellman target. Means start uniform in ``[-init_range, init_range]^D``, stds in
    ``[0, sigma_max]`` (see :class:`~sb3_sap.ActionParticlePolicy`).
    """

    optimizer: th.optim.Optimizer
    target_means: th.Tensor
    target_stds: th.Tensor

    def __init__(self, n_particles: int, action_dim: int, sigma_max: float, init_range: float = 1.0) -> None:
        super().__init__()
        self.n_particles = n_particles
        self.action_dim = action_dim
        self.sigma_max = sigma_max
        self.init_range = init_range
        self.means = nn.Parameter(th.empty(n_particles, action_dim).uniform_(-init_range, init_range))
        self.stds = nn.Parameter(th.empty(n_particles, action_dim).uniform_(0.0, sigma_max))
        self.register_buffer("target_means", self.means.detach().clone())
        self.register_buffer("target_stds", self.stds.detach().clone())

    def sample(
        self, target: bool = False, noise: th.Tensor | None = None, n_sets: int | None = None
    ) -> tuple[th.Tensor, th.Tensor]:
        """
        Draw one action per particle (of the ``target`` copies, or the online ones), ``clip(mu_i + sigma_i * eps_i,
        -1, 1)``, whose clip stops the gradient where it is active. One draw ``(N, D)`` serves a whole minibatch, as in
        the authors' code; ``n_sets`` draws ``(n_sets, N, D)`` independent ones. eps is ``noise``, or drawn.

        :return: the actions and the eps used, both of the same shape
        """
        means, stds = (self.target_means, self.target_stds) if target else (self.means, self.stds)
        if noise is None:
            shape = means.shape if n_sets is None else (n_sets, *means.shape)
            noise = th.randn(shape, dtype=means.dtype, device=means.device)
        return th.clamp(means + stds * noise, -1.0, 1.0), noise

    @th.no_grad()
    def sample_random_particle(self, n_actions: int) -> th.Tensor:
        """:return: ``(n_actions, D)`` actions of the authors' warm-up: each a uniformly picked particle's sample"""
        index = th.randint(self.n_particles, (n_actions,), device=self.means.device)
        noise = th.randn(n_actions, self.action_dim, device=self.means.device)
        return th.clamp(self.means[index] + self.stds[index] * noise, -1.0, 1.0)

    @th.no_grad()
    def constrain_(self) -> None:
        """Clip the stds to ``[0, sigma_max]`` and project the means back into the action box."""
        self.stds.clamp_(0.0, self.sigma_max)
        self.means.copy_(project_to_box(self.means))

    @th.no_grad()
    def resample_(self, mode: str, d_min: float) -> th.Tensor:
        """
        Replace crowded particles (eq. 9) by ``mode`` (SAP's ``resampling``), drawn as at the start; each resampled
        particle overwrites its target copy.

        :return: the number of resampled particles, as a tensor (reading it would wait on the device)
        """
        if mode == "none":
            return th.zeros((), dtype=th.long, device=self.means.device)
        if mode == "random":
            candidates = th.empty_like(self.means).uniform_(-self.init_range, self.init_range)
            new_means, resampled = sequential_resample(self.means, candidates, d_min)
        elif mode == "dpp":
            resampled = crowded_mask(self.means, d_min)
            new_means = self.means.clone()
            n_dropped = int(resampled.sum())
            if n_dropped > 0:
                candidates = th.empty(DPP_CANDIDATES_PER_PARTICLE * n_dropped, self.action_dim, device=self.means.device)
                candidates.uniform_(-self.init_range, self.init_range)
                picked = dpp_select(self.means[~resampled], candidates, n_dropped)
                new_means[resampled] = candidates[picked]
        else:
            raise ValueError(f"Unknown resampling mode {mode!r}: expected 'random', 'dpp' or 'none'")
        new_stds = th.empty_like(self.stds).uniform_(0.0, self.sigma_max)
        mask = resampled.unsqueeze(-1)
        self.means.copy_(new_means)
        self.stds.copy_(th.where(mask, new_stds, self.stds))
        self.target_means.copy_(th.where(mask, self.means, self.target_means))
        self.target_stds.copy_(th.where(mask, self.stds, self.target_stds))
        return resampled.sum()

    @th.no_grad()
    def update_targets_(self, tau: float) -> None:
        """Polyak-average the target particles towards the online ones."""
        polyak_update([self.means, self.stds], [self.target_means, self.target_stds], tau)

    @th.no_grad()
    def diagnostics(self, d_min: float) -> dict[str, th.Tensor]:
        """
        :return: as tensors, the two panels of the paper's Fig. 1, ``particle_mean_distance`` (over pairs of distinct
            particles) and ``particle_close_pairs`` (closer than ``d_min``); ``sigma_mean``; ``particle_on_bound``, the
            fraction of means on the box's surface (where the projection keeps a mean that Adam's steps walked out
            through noise); and ``particle_mean_rms``, the root mean square of the mean coordinates, what a task's
            control cost sees
        """
        distances = th.cdist(self.means, self.means)
        n_pairs = max(self.n_particles * (self.n_particles - 1), 1)
        upper = th.triu(th.ones_like(distances, dtype=th.bool), diagonal=1)
        return {
            "particle_mean_distance": distances.sum() / n_pairs,
            "particle_close_pairs": (distances.lt(d_min) & upper).sum(),
            "sigma_mean": self.stds.mean(),
            "particle_on_bound": self.means.abs().amax(dim=-1).ge(1.0 - ON_BOUND_TOLERANCE).float().mean(),
            "particle_mean_rms": self.means.square().mean().sqrt(),
        }
