"""The method registry: which model kinds need PyTorch before evaluate and enhance accept them,
and the batched form of the filter methods."""
import numpy as np
import pytest
from helpers import batched_equals_alone
from motions import swinging_skeleton

from mhad_ext.core.skeletons import MHAD16
from mhad_ext.methods import registry
from mhad_ext.methods.method import Method, MethodContext


def test_a_model_kind_needs_pytorch_only_when_a_method_using_it_does(monkeypatch):
    """The autoencoder's and BRACE's models are used only by PyTorch methods, so evaluate
    --model / --brace-model refuse them up front without PyTorch; a model of a kind whose
    methods are plain numpy (the toy of tests/system/test_toy_method.py) is accepted without
    it, and a kind no method uses needs nothing."""
    assert registry.model_needs_torch("ae")
    assert registry.model_needs_torch("brace")
    toy = Method("toy-offset", "builtins:abs", "the input plus an offset", False,
                 needs=("offset",), default=False)
    monkeypatch.setitem(registry.METHODS, toy.name, toy)
    assert not registry.model_needs_torch("offset")
    mixed = Method("toy-net", "builtins:abs", "a network on the offset", False,
                   needs=("offset",), torch=True, default=False)
    monkeypatch.setitem(registry.METHODS, mixed.name, mixed)
    assert registry.model_needs_torch("offset")
    assert not registry.model_needs_torch("no-such-kind")


@pytest.mark.parametrize("name", ["kf", "kf-rts", "tkf", "tkf-paper", "tkf-centred", "tkf-rts"])
def test_the_batched_filters_equal_one_call_per_sequence(name):
    """evaluate runs kf, kf-rts and the TKF methods of many sequences in one filter call per
    group of equal parameters (kalman.filter_many): each output equals the method run on that
    sequence alone within 1e-9 mm, with the same missing samples, here with 2 groups (another
    r), masks, NaN samples and a final run of missing input longer than max_gap_s (blanked in
    both, and not lengthened by the padding of the shorter sequences)."""
    m = registry.METHODS[name]
    xs, masks, ctxs = [], [], []
    for k, n in enumerate((40, 61, 75, 90, 120)):
        rng = np.random.default_rng(60 + k)
        x = swinging_skeleton(MHAD16.parents, n, seed=30 + k) + rng.normal(0, 40.0, (n, 16, 3))
        mask = rng.random((n, 16)) > 0.1
        x[5:8, 3] = np.nan
        xs.append(x)
        masks.append(mask)
        ctxs.append(MethodContext(fps=30.0, skeleton=MHAD16,
                                  params={"r": 900.0 if k % 2 else 2500.0}))
    masks[1][-20:, 4] = False                      # 20 frames at 30 Hz: longer than 0.5 s
    many = batched_equals_alone(m, xs, masks, ctxs)
    assert np.isnan(many[1][-20:, 4]).all() and np.isfinite(many[1][-21, 4]).all()
