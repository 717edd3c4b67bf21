"""Controllers for the leg: PID and stable-baselines3 policies."""
