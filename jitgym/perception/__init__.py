"""Env-side perception: backends (oracle, trackers), target lock, LiDAR–Kalman target fusion."""
