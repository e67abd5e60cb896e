"""asu-dr-bench: RL vs MPC for demand response of a nitrogen air separation unit."""
