"""Building a pi0 base on a CPU: scripted expert, demonstrations, behaviour cloning, base evaluation."""
