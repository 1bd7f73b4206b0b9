"""The frozen pi0 base controller (lerobot's PI0Policy) and the small builder for tests and CPU bases."""
