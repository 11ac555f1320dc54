"""`marl_ribppo.config.deep_merge` and `plain_copy` on configuration trees: what the
one-line definition with `copy.deepcopy` gives, key order included, sharing nothing."""

import copy
from collections import OrderedDict
from collections.abc import Mapping

from hypothesis import given, settings
from hypothesis import strategies as st

from marl_ribppo.config import deep_merge, plain_copy

atoms = st.one_of(
    st.none(), st.booleans(), st.integers(), st.floats(allow_nan=False), st.text(max_size=3)
)
keys = st.sampled_from(["a", "b", "c", "hdv", "ego", "shield", "params"])
trees = st.recursive(
    atoms,
    lambda inner: st.one_of(
        st.lists(inner, max_size=3),
        st.lists(inner, max_size=3).map(tuple),
        st.dictionaries(keys, inner, max_size=4),
    ),
    max_leaves=20,
)
tables = st.dictionaries(keys, trees, max_size=5)


def reference(base: Mapping, overrides: Mapping) -> dict:
    """The definition: a deep copy of base, overrides merged table by table."""
    out = copy.deepcopy(dict(base))
    for key, value in overrides.items():
        if isinstance(value, Mapping) and isinstance(out.get(key), Mapping):
            out[key] = reference(out[key], value)
        else:
            out[key] = copy.deepcopy(value)
    return out


def same(a, b) -> bool:
    """Equal, of the same types, with dict keys in the same order, all the way down."""
    if type(a) is not type(b):
        return False
    if isinstance(a, dict):
        return list(a) == list(b) and all(same(a[k], b[k]) for k in a)
    if isinstance(a, list | tuple):
        return len(a) == len(b) and all(same(x, y) for x, y in zip(a, b, strict=True))
    return a == b


def mutable_ids(tree, found=None) -> set[int]:
    found = set() if found is None else found
    if isinstance(tree, dict | list):
        found.add(id(tree))
    if isinstance(tree, dict):
        for v in tree.values():
            mutable_ids(v, found)
    elif isinstance(tree, list | tuple):
        for v in tree:
            mutable_ids(v, found)
    return found


@settings(max_examples=300, deadline=None)
@given(tables, tables)
def test_deep_merge_is_the_deepcopy_definition_and_shares_nothing(base, overrides):
    merged = deep_merge(base, overrides)
    assert same(merged, reference(base, overrides))
    inputs = mutable_ids(base) | mutable_ids(overrides)
    assert not mutable_ids(merged) & inputs


@settings(max_examples=200, deadline=None)
@given(trees)
def test_plain_copy_is_a_deep_copy(tree):
    copied = plain_copy(tree)
    assert same(copied, copy.deepcopy(tree))
    assert not mutable_ids(copied) & mutable_ids(tree)


def test_other_types_are_deep_copied_with_their_type():
    inner = OrderedDict(x=[1, 2])
    copied = plain_copy({"t": inner, "s": {1, 2}})
    assert type(copied["t"]) is OrderedDict and copied["t"] == inner
    assert copied["t"] is not inner and copied["t"]["x"] is not inner["x"]
    assert copied["s"] == {1, 2}
    # a merge by hand: nested tables merged, lists replaced, new keys after the base's
    merged = deep_merge({"a": {"x": 1, "y": [1]}, "b": 2}, {"c": 3, "a": {"y": [2], "z": 0}})
    assert merged == {"a": {"x": 1, "y": [2], "z": 0}, "b": 2, "c": 3}
    assert list(merged) == ["a", "b", "c"] and list(merged["a"]) == ["x", "y", "z"]
