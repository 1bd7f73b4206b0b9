"""The steering trainer (SAC on the semi-Markov problem), its configuration, evaluation and checkpoints."""
