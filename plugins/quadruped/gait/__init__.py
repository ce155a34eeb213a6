"""The Go1 joystick gait: trained with Brax PPO in MuJoCo Playground (`train_ppo`), exported (`export`), and run
without JAX (`controller`)."""
