"""Obstacle avoidance geometry: shapes (circles, walls, groups), their limit cycles, and the
obstacles the action selection chooses from (pure functions, no state of their own)."""
