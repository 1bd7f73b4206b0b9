"""LIBERO through lerobot's env, rendered only at decision points, and its scene assets."""
