"""Quadruped navigation: a Unitree Go1 with a frozen Brax-PPO gait (MuJoCo Playground), past a pillar."""
