"""Solvers over the simulated twin: Replay and chunked sampling MPC (docs/solve.md)."""

from .solver import SOLVERS, SolveResult, rollout_batch, solve, solve_mpc, solve_replay

__all__ = ["SOLVERS", "SolveResult", "rollout_batch", "solve", "solve_mpc", "solve_replay"]
