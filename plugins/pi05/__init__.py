"""π0.5 (Physical Intelligence) vision-language-action backbone in plain PyTorch: PaliGemma prefix, Gemma action
expert with adaptive RMS norms, flow matching, and loaders for LeRobot / openpi checkpoints."""
