"""The method registry: which model kinds need PyTorch before evaluate and enhance accept them."""
from mhad_ext.methods import registry
from mhad_ext.methods.method import Method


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
