"""The lerobot policy "tarc": its configuration, model and processors (lerobot's module naming)."""
