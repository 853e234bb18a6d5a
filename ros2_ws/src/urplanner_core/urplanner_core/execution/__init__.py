"""Executing and re-planning joint trajectories: the pure logic of the fake arm and replanner."""
