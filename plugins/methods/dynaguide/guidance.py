"""What DynaGuide needs from a backbone and the steered-policy wrapper their guided samplers share: both are part of
the plugin API now (:mod:`more_framework.plugin_api.guidance`; one `SamplerGuidance` per backbone, registered
through the ``more_register_sampler_guidance`` hook; the built-in ones are :mod:`.ddim` and :mod:`.flow`). This
module re-exports them so that earlier imports keep working."""

from more_framework.plugin_api import GuidedPolicy, SamplerGuidance

__all__ = ["GuidedPolicy", "SamplerGuidance"]
