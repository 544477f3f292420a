"""registry.Registry (flows, matchers, plug-ins) and timing.Timings."""
import time

import pytest

import gotrack_cv as g
from gotrack_cv.core.registry import Registry
from gotrack_cv.core.timing import Timings


class Thing:
    def __init__(self, size=1, opts=None):
        self.size, self.opts = size, opts or {}


def test_registry_presets_override_and_errors():
    reg = Registry("thing", "kind", lambda o: isinstance(o, Thing), "a Thing")
    reg.register("Big", Thing, size=10, opts={"a": 1, "b": 2})
    reg.register("plain", Thing)
    assert reg.available() == ["big", "plain"]
    t = reg.create("BIG", opts={"b": 3})
    assert t.size == 10 and t.opts == {"a": 1, "b": 3}  # dict options merge one level, kwargs win
    assert reg.create("big", size=2).size == 2
    obj = Thing()
    assert reg.create(obj) is obj
    with pytest.raises(g.InvalidInputError, match=r"thing: unknown kind 'nope'; available: \['big', 'plain'\]"):
        reg.create("nope")
    with pytest.raises(g.InvalidInputError, match="expected a kind name or a Thing"):
        reg.create(3)


def test_flow_and_matcher_registries_are_registries():
    from gotrack_cv.core.flow import FLOWS
    from gotrack_cv.matchers import MATCHERS

    assert g.available_flows() == FLOWS.available() and g.available_matchers() == MATCHERS.available()
    assert g.create_flow("dis").name == "dis_ultrafast" and g.create_flow("dis").dis.getFinestScale() == 0
    m = g.create_matcher("flow+contour", flow={"stride": 3})
    assert m.matchers[0].params.stride == 3 and m.matchers[0].shading is None  # preset shading=False kept
    with pytest.raises(g.InvalidInputError, match="unknown option"):
        g.create_matcher("contour", nonsense=1)


def test_timings_accumulate_per_stage():
    ms = {}
    tm = Timings(ms)
    for _ in range(2):
        with tm.stage("a"):
            time.sleep(0.01)
    with pytest.raises(RuntimeError):
        with tm.stage("b"):
            raise RuntimeError("counted anyway")
    assert ms["a"] >= 18 and "b" in ms
    other = Timings()
    other.add("a", 5.0)
    tm.merge(other)
    tm.merge({"c": 1.0})
    assert ms["a"] >= 23 and ms["c"] == 1.0
