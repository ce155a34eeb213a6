"""ManiSkill3 tabletop tasks (Panda, CPU simulation, state observations): ``push_wall`` and
``push_pillars``.

Needs ``mani-skill==3.0.1``; rendering additionally needs a Vulkan driver (``scripts/setup_lavapipe.sh``)."""
