"""The ``dynaguide`` baseline (Du et al., DynaGuide): inference-time steering by a learned dynamics model.

* :mod:`.dynamics` — the model ``h(c_t, a) -> predicted final state`` and the guidance metric.
* :mod:`.ddim` — guided DDIM sampling for the Diffusion Policy backbone.
* :mod:`.flow` — guided Euler (flow-matching) sampling for the π0.5 backbone.
* :mod:`.method` — the method plugin: trains the dynamics model on the editing data, builds the steered policy.
"""

from .ddim import DynaGuidePolicy
from .dynamics import DynamicsModel, guidance_metric
from .flow import FlowDynaGuidePolicy
from .method import DynaGuideMethod

__all__ = ["DynaGuideMethod", "DynaGuidePolicy", "DynamicsModel", "FlowDynaGuidePolicy", "guidance_metric"]
