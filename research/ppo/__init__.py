"""Policy-gradient learners of the rate policy (benchmark 2's PPO and residual arms) on the batched engine."""
