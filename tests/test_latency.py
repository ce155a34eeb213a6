"""The latency comparison: interleaved calls with alternating order, and a ratio that survives load bursts."""

import torch

from more_framework.eval.latency import compare_latency, latency_ratio


class _Recorder(torch.nn.Module):
    def __init__(self, name, log):
        super().__init__()
        self.name, self.log = name, log

    def predict_action_chunk(self, obs, generator=None):
        self.log.append(self.name)
        return obs["x"]


def test_calls_interleave_and_alternate_order():
    log = []
    lat = compare_latency({"base": _Recorder("b", log), "edited": _Recorder("e", log)}, {"x": torch.zeros(1)},
                          repeats=4, warmup=1)
    assert log == ["b", "e"] + ["b", "e", "e", "b", "b", "e", "e", "b"]
    assert all(len(v["times_s"]) == 4 and v["median_s"] > 0 for v in lat.values())


def test_paired_ratio_is_robust_to_load_changing_during_the_measurement():
    # the machine gets 3x slower for the last rounds: the ratio of medians is thrown off, the paired one is not
    base = [1.0, 1.0, 1.0, 3.0, 3.0]
    edited = [1.0, 1.0, 3.0, 3.0, 3.0]
    lat = {"base": {"times_s": base}, "edited": {"times_s": edited}}
    assert latency_ratio(lat) == 1.0
    lat["edited"]["times_s"] = [1.1 * t for t in base]
    assert abs(latency_ratio(lat) - 1.1) < 1e-9


def test_cpu_time_ratio_is_reported_beside_the_wall_clock_one():
    lat = {"base": {"times_s": [1.0, 5.0], "cpu_s": [1.0, 1.0]},
           "edited": {"times_s": [5.0, 1.0], "cpu_s": [1.0, 1.0]}}
    assert latency_ratio(lat, clock="cpu") == 1.0
    import pytest

    with pytest.raises(KeyError):
        latency_ratio(lat, clock="gpu")
