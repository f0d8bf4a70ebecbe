"""Genetic-algorithm baseline (pygad): a path as a fixed number of via-poses.

Genes: ``n_via`` via-poses between the start and the goal, each ``[x, y, theta]`` (2D) or
``[x, y, z, rx, ry, rz]`` (3D; a rotation vector applied to the start attitude, within +-pi/2).
Fitness (maximized): ``-(length + r * turning + 10 D f + 1000 D p)`` with ``D`` the workspace
diagonal, ``f`` the fraction of the ``samples`` poses per segment whose certified clearance bound
is below the margin and ``p`` their mean depth below it (a collision-free candidate pays neither).
The whole population is scored in one vectorized batch per generation. The run stops at the
generation cap or the time limit; the best individual is then checked exactly at the validation
resolution, and only a free one is reported as a success.
"""

from __future__ import annotations

import time

import numpy as np
from scipy.spatial.transform import Rotation

from retrieval.planning._collision import BodyChecker, resolution
from retrieval.planning._result import PlannerResult
from retrieval.tolerances import TOL
from retrieval.validation import pose_rotations

__all__ = ["plan_ga"]


def _decode(sol, scenario, n_via):
    """Genes (pop, n_via * g) -> pose rows (pop, n_via + 2, 3 | 7)."""
    d = scenario.dim
    pop = len(sol)
    start = np.asarray(scenario.start, float)
    g = 3 if d == 2 else 6
    V = sol.reshape(pop, n_via, g)
    if d == 2:
        via = V
        goal = np.empty((pop, 1, 3))
        goal[:, 0, :2] = scenario.goal_position
        go = scenario.goal_orientation
        goal[:, 0, 2] = V[:, -1, 2] if go is None else go
        rows = np.concatenate([np.broadcast_to(start, (pop, 1, 3)), via, goal], axis=1)
        return rows
    q0 = Rotation.from_quat(start[3:])
    q = (Rotation.from_rotvec(V[..., 3:].reshape(-1, 3)) * q0).as_quat().reshape(pop, n_via, 4)
    via = np.concatenate([V[..., :3], q], axis=-1)
    goal = np.empty((pop, 1, 7))
    goal[:, 0, :3] = scenario.goal_position
    go = scenario.goal_orientation
    goal[:, 0, 3:] = q[:, -1] if go is None else np.asarray(go, float)
    return np.concatenate([np.broadcast_to(start, (pop, 1, 7)), via, goal], axis=1)


def _sample(rows, dim, samples):
    """Poses along every segment of every path: (pop, n, k) -> (pop, (n - 1) * samples, k)."""
    t = (np.arange(samples) + 0.5) / samples
    A, B = rows[:, :-1], rows[:, 1:]
    pos = A[..., None, :dim] + t[:, None] * (B[..., None, :dim] - A[..., None, :dim])
    if dim == 2:
        th = A[..., None, 2] + t * (B[..., None, 2] - A[..., None, 2])
        out = np.concatenate([pos, th[..., None]], axis=-1)
    else:
        # nlerp is enough for a penalty; the final check interpolates exactly (slerp).
        qa, qb = A[..., None, 3:], B[..., None, 3:]
        sgn = np.sign(np.sum(qa * qb, axis=-1, keepdims=True))
        q = qa + t[:, None] * (sgn * qb - qa)
        q /= np.linalg.norm(q, axis=-1, keepdims=True)
        out = np.concatenate([pos, q], axis=-1)
    pop = rows.shape[0]
    return out.reshape(pop, -1, out.shape[-1])


def _turning(rows, dim):
    if dim == 2:
        return np.abs(np.diff(rows[..., 2], axis=1)).sum(axis=1)
    qa, qb = rows[:, :-1, 3:], rows[:, 1:, 3:]
    c = np.clip(np.abs(np.sum(qa * qb, axis=-1)), 0.0, 1.0)
    return (2 * np.arccos(c)).sum(axis=1)


def plan_ga(
    scenario,
    *,
    time_limit=10.0,
    seed=0,
    n_via=4,
    population=40,
    generations=300,
    samples=12,
    margin=None,
):
    """GA over via-poses with pygad; see the module docstring."""
    import pygad  # optional dependency (bench extra), the GA baseline only

    t0 = time.perf_counter()
    d = scenario.dim
    step, _ = resolution(scenario)
    checker = BodyChecker(scenario, margin=0.5 * step if margin is None else margin)
    lo, hi = scenario.lower, scenario.upper
    diag = float(np.linalg.norm(hi - lo))
    start = np.asarray(scenario.start, float)
    goal = scenario.goal_position
    g = 3 if d == 2 else 6
    if d == 2:
        space = [
            {"low": float(lo[0]), "high": float(hi[0])},
            {"low": float(lo[1]), "high": float(hi[1])},
        ]
        space.append({"low": float(start[2] - np.pi), "high": float(start[2] + np.pi)})
    else:
        space = [{"low": float(lo[k]), "high": float(hi[k])} for k in range(3)]
        space += [{"low": -np.pi / 2, "high": np.pi / 2}] * 3
    gene_space = space * n_via
    rng = np.random.default_rng(seed)
    # Start from noisy straight lines: the GA's usual initialisation for path problems.
    t = (np.arange(1, n_via + 1) / (n_via + 1))[:, None]
    line = start[:d] + t * (goal - start[:d])
    init = np.empty((population, n_via, g))
    init[..., :d] = line + rng.normal(0, 0.25, (population, n_via, d)) * (hi - lo)
    init[..., :d] = np.clip(init[..., :d], lo, hi)
    if d == 2:
        init[..., 2] = start[2] + rng.normal(0, 1.0, (population, n_via))
        init[..., 2] = np.clip(init[..., 2], start[2] - np.pi, start[2] + np.pi)
    else:
        init[..., 3:] = np.clip(rng.normal(0, 0.5, (population, n_via, 3)), -np.pi / 2, np.pi / 2)
    init = init.reshape(population, -1)
    w = 1000.0 * diag
    r_b = checker.r_body
    evals = [0]

    def fitness(ga, sols, idx):
        sols = np.atleast_2d(np.asarray(sols, float))
        rows = _decode(sols, scenario, n_via)
        S = _sample(rows, d, samples)
        pop, m, k = S.shape
        flat = S.reshape(-1, k)
        c = np.minimum(
            checker.lower_bound(flat, cutoff=checker.margin + TOL.zero),
            checker.wall_clearance(flat[:, :d], pose_rotations(flat, d)),
        ).reshape(pop, m)
        depth = np.clip(checker.margin - c, 0.0, None)
        frac = (depth > 0).mean(axis=1)
        length = np.linalg.norm(np.diff(rows[..., :d], axis=1), axis=-1).sum(axis=1)
        cost = length + r_b * _turning(rows, d) + 10.0 * diag * frac + w * depth.mean(axis=1)
        evals[0] += pop
        return list(-cost)

    def on_generation(ga):
        if time.perf_counter() - t0 > time_limit:
            return "stop"
        return None

    ga = pygad.GA(
        num_generations=int(generations),
        num_parents_mating=max(2, population // 2),
        fitness_func=fitness,
        fitness_batch_size=population,
        initial_population=init,
        gene_space=gene_space,
        parent_selection_type="rank",
        keep_elitism=2,
        crossover_type="single_point",
        mutation_type="random",
        mutation_percent_genes=20,
        random_seed=int(seed),
        on_generation=on_generation,
        suppress_warnings=True,
    )
    ga.run()
    best, best_fit, _ = ga.best_solution(pop_fitness=ga.last_generation_fitness)
    rows = _decode(np.asarray(best, float)[None], scenario, n_via)[0]
    elapsed = time.perf_counter() - t0
    info = {
        "generations": int(ga.generations_completed),
        "population": population,
        "n_via": n_via,
        "evaluations": evals[0],
        "best_cost": float(-best_fit),
    }
    if elapsed > time_limit * 1.05 and ga.generations_completed < generations:
        info["stopped_by_time_limit"] = True
    free = checker.path_valid(rows)
    if not free:
        return PlannerResult("failure", "no_collision_free_individual", rows, elapsed, info)
    return PlannerResult("success", None, rows, elapsed, info)
