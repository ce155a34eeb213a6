"""edit.redirect_until_step: the redirect term sees only the undesired-mode windows before that step."""

from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent


def _edit_inputs(ws, monkeypatch, *over):
    """The windows edit_policy hands to run_edit for target left, with the spec's settings and ``over``."""
    from test_sweep import TINY_EDIT

    import more_framework.method.more as more
    from more_framework.engine import load_editing_data
    from more_framework.method.more import edit_policy
    from more_framework.resolve import resolve_spec
    from more_framework.spec.loader import load_spec

    spec = load_spec(ROOT / "specs/push_t.yaml", [f"zoo={ws / 'zoo'}", f"data.dataset={ws / 'demos'}", *TINY_EDIT,
                                                  *over])
    r = resolve_spec(spec)
    base = r.load_base()
    data = load_editing_data(r, spec, base)
    seen = {}
    monkeypatch.setattr(more, "run_edit", lambda base, ext, clf, des_tr, und_tr, des_va, und_va, *a, **k:
                        seen.update(des_tr=des_tr, und_tr=und_tr, des_va=des_va, und_va=und_va))
    edit_policy(base, r.extractor, None, data, ("left",), spec.edit, seed=0)
    return seen


def test_only_windows_before_the_step_are_redirected_and_retain_keeps_every_window(tiny_push_t_ws, monkeypatch):
    full = _edit_inputs(tiny_push_t_ws, monkeypatch)
    cut = _edit_inputs(tiny_push_t_ws, monkeypatch, "edit.redirect_until_step=10")
    assert int(full["und_tr"].step.max()) >= 10  # the demonstrations are longer than the cut
    for part in ("und_tr", "und_va"):
        assert bool((cut[part].step < 10).all())
        assert len(cut[part]) == int((full[part].step < 10).sum()) < len(full[part])
    for part in ("des_tr", "des_va"):  # the retain term is unchanged
        assert len(cut[part]) == len(full[part])


def test_the_step_must_be_positive():
    from more_framework.spec.loader import SpecError, load_spec

    with pytest.raises(SpecError, match="redirect_until_step"):
        load_spec(ROOT / "specs/push_t.yaml", ["edit.redirect_until_step=0"])
