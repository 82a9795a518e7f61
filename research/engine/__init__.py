"""Fast training engines for the research trainers: the same updates as services.dqn, fewer microseconds."""
