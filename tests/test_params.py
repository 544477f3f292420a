"""Settings: every public ``Params`` dataclass is small (<= 20 fields, grouped by component) and
documents each field on its line, and the one shared check (:func:`gotrack_cv.core.params.check_params`)
names the field, what it expects and what it got."""
import dataclasses
import importlib
import inspect
import pkgutil
import re

import pytest

import gotrack_cv as gt
from gotrack_cv.core.errors import InvalidInputError, InvalidTypeError
from gotrack_cv.core.params import check_params
from gotrack_cv.fit.optimize import FitParams
from gotrack_cv.pose.estimate import RefinementParams, RetrievalParams

MAX_FIELDS = 20


def _all_params():
    found = {}
    for info in pkgutil.walk_packages(gt.__path__, "gotrack_cv."):
        if info.name.startswith("gotrack_cv.app.") and info.name.rsplit(".", 1)[1] in ("metrics", "io", "viz"):
            continue  # the aliases of moved modules
        mod = importlib.import_module(info.name)
        for obj in vars(mod).values():
            if not inspect.isclass(obj):
                continue
            for c in (obj, *(v for v in vars(obj).values() if inspect.isclass(v))):
                if dataclasses.is_dataclass(c) and c.__name__.endswith("Params") and c.__module__ == info.name:
                    found[c.__qualname__] = c
    return found


PARAMS = _all_params()


def test_every_public_params_has_at_most_20_fields():
    assert {"PoseEstimator.Params", "RetrievalParams", "RefinementParams", "PnPParams", "JointRefiner.Params",
            "TrackerGoTrack.Params", "PointParams", "JointParams", "RecoveryParams"} <= set(PARAMS)
    over = {n: len(dataclasses.fields(c)) for n, c in PARAMS.items() if len(dataclasses.fields(c)) > MAX_FIELDS}
    assert {n: k for n, k in over.items()} == {}, "Params over 20 fields: group them by component"


@pytest.mark.parametrize("name", sorted(n for n, c in PARAMS.items() if c.__module__.startswith(
    ("gotrack_cv.pose", "gotrack_cv.core", "gotrack_cv.tracking"))))
def test_each_field_is_documented_on_its_line(name):
    cls = PARAMS[name]
    own = {f.name for f in dataclasses.fields(cls)} - {f.name for b in cls.__mro__[1:] if dataclasses.is_dataclass(b)
                                                       for f in dataclasses.fields(b)}
    src = inspect.getsource(cls)
    bare = [f for f in own if not re.search(rf"^\s+{f}: [^\n]*#\s*\S", src, re.MULTILINE)]
    assert not bare, f"{name}: fields without a comment on their line: {bare}"


@dataclasses.dataclass
class _Sample:
    n: int = 3
    w: float = 0.5
    r: float = 0.5
    kind: str = "a"
    nested: RetrievalParams = dataclasses.field(default_factory=RetrievalParams)
    other: object = None
    off: int | None = None


@pytest.mark.parametrize("change, error, message", [
    (dict(n=0), InvalidInputError, r"_Sample\.n: expected a number >= 1, got 0"),
    (dict(n=True), InvalidInputError, r"_Sample\.n: expected a number >= 1, got True"),  # a bool is no count
    (dict(n=float("inf")), InvalidInputError, r"_Sample\.n: expected a number >= 1, got inf"),
    (dict(w=0.0), InvalidInputError, r"_Sample\.w: expected a positive number, got 0.0"),
    (dict(w="1"), InvalidInputError, r"_Sample\.w: expected a positive number, got '1'"),
    (dict(r=1.5), InvalidInputError, r"_Sample\.r: expected a ratio in \(0, 1\], got 1.5"),
    (dict(r=0.0), InvalidInputError, r"_Sample\.r: expected a ratio in \(0, 1\]"),
    (dict(kind="c"), InvalidInputError, r"_Sample\.kind: expected one of 'a', 'b', got 'c'"),
    (dict(nested={"box_px": 64}), InvalidTypeError, r"_Sample\.nested: expected RetrievalParams, got dict"),
    (dict(other=3), InvalidTypeError, r"_Sample\.other: expected RefinementParams or None, got int"),
])
def test_check_params_names_the_field_and_what_it_expects(change, error, message):
    rules = dict(at_least={"n": 1, "off": 2}, positive=("w",), ratio=("r",), choices={"kind": ("a", "b")},
                 kinds={"other": RefinementParams})
    check_params(_Sample(), **rules)  # the defaults pass; None passes every rule (off, other)
    check_params(_Sample(r=1.0, other=RefinementParams()), **rules)
    with pytest.raises(error, match=message):
        check_params(dataclasses.replace(_Sample(), **change), **rules)


@pytest.mark.parametrize("make, message", [
    (lambda: gt.PoseEstimator.Params(top_k=-1), r"PoseEstimator\.Params\.top_k: expected a number >= 0, got -1"),
    (lambda: gt.PoseEstimator.Params(method="dino"), r"PoseEstimator\.Params\.method: expected one of 'classical'"),
    (lambda: gt.PoseEstimator.Params(method="combined", n_learned=12),
     r"PoseEstimator\.Params\.n_learned: expected 1 \.\. top_k - 1 for method 'combined', got 12"),
    (lambda: gt.PoseEstimator.Params(retrieval=RetrievalParams(box_px=8)), r"RetrievalParams\.box_px: expected a number >= 16"),
    (lambda: RetrievalParams(interior_weight=1.5), r"RetrievalParams\.interior_weight: expected a number in \[0, 1\]"),
    (lambda: RetrievalParams(grid_fill=0), r"RetrievalParams\.grid_fill: expected a ratio"),
    (lambda: RefinementParams(n_full=-1), r"RefinementParams\.n_full: expected a number >= 0"),
    (lambda: RefinementParams(refiner=gt.GoTrackRefiner.Params()), r"RefinementParams\.refiner: expected JointRefiner\.Params"),
    (lambda: gt.PoseEstimator.Params(refinement=gt.JointRefiner.Params()), r"PoseEstimator\.Params\.refinement: expected RefinementParams"),
    (lambda: gt.PnPParams(threshold=0), r"PnPParams\.threshold: expected a positive number, got 0"),
    (lambda: gt.PnPParams(method="ransac"), r"PnPParams\.method: expected one of 'epnp'"),
    (lambda: gt.PnPParams(confidence=1.5), r"PnPParams\.confidence: expected a ratio"),
    (lambda: gt.GoTrackRefiner.Params(iterations=0), r"GoTrackRefiner\.Params\.iterations: expected a number >= 1"),
    (lambda: gt.GoTrackRefiner.Params(crop_size=16), r"GoTrackRefiner\.Params\.crop_size: expected a number >= 32"),
    (lambda: gt.JointRefiner.Params(crop_size=16), r"JointRefiner\.Params\.crop_size: expected a number >= 32"),
    (lambda: gt.JointRefiner.Params(min_score=-0.1), r"JointRefiner\.Params\.min_score: expected a number >= 0"),
])
def test_bad_settings_fail_where_they_are_written(make, message):
    with pytest.raises((InvalidInputError, InvalidTypeError), match=message):
        make()


def test_the_estimator_refuses_settings_of_another_kind(box, camera):
    with pytest.raises(InvalidTypeError, match=r"params: expected PoseEstimator\.Params, got RetrievalParams"):
        gt.PoseEstimator(box, camera, RetrievalParams())


def test_the_trackers_old_flat_settings_still_work_and_name_their_new_place():
    """``TrackerGoTrack.Params(flow="farneback")`` (the form of earlier releases) sets ``points.flow``
    for one more release, with a DeprecationWarning naming the new place; reading works the same way."""
    P = gt.TrackerGoTrack.Params
    with pytest.warns(DeprecationWarning) as got:
        p = P(flow="farneback", flow_kwargs={"levels": 2})
        q = P(budget_ms=5.0, edges=False, seed=3)
    said = [str(w.message) for w in got]
    assert said[0].startswith("TrackerGoTrack.Params.flow moved to TrackerGoTrack.Params.points.flow: "
                              "write TrackerGoTrack.Params(points=PointParams(flow=...))")
    assert [s.split(":")[0] for s in said[1:]] == [
        "TrackerGoTrack.Params.flow_kwargs moved to TrackerGoTrack.Params.points.flow_kwargs",
        "TrackerGoTrack.Params.budget_ms moved to TrackerGoTrack.Params.recovery.budget_ms",
        "TrackerGoTrack.Params.edges moved to TrackerGoTrack.Params.joint.edges"]
    with pytest.warns(DeprecationWarning, match=r"\.fit moved to TrackerGoTrack\.Params\.joint\.points_fit"):
        r = P(fit=FitParams(iterations=7))
    assert p == P(points=gt.TrackerGoTrack.PointParams(flow="farneback", flow_kwargs={"levels": 2}))
    assert q == P(recovery=gt.TrackerGoTrack.RecoveryParams(budget_ms=5.0), joint=gt.TrackerGoTrack.JointParams(edges=False),
                  seed=3)
    assert r.joint.points_fit.iterations == 7
    with pytest.warns(DeprecationWarning, match=r"\.lk_window moved to TrackerGoTrack\.Params\.points\.lk_window"):
        assert p.lk_window == 11
    with pytest.raises(InvalidInputError, match=r"TrackerGoTrack\.Params\.points\.tau_i: expected a ratio"), \
            pytest.warns(DeprecationWarning):
        P(tau_i=1.5)  # checked where it lands
    with pytest.raises(TypeError):
        P(no_such_setting=1)
    with pytest.raises(AttributeError, match="no_such_setting"):
        P().no_such_setting


def test_the_trackers_groups_are_checked():
    with pytest.raises(InvalidTypeError, match=r"TrackerGoTrack\.Params\.points: expected PointParams, got dict"):
        gt.TrackerGoTrack.Params(points={"n_points": 10})
    with pytest.raises(InvalidInputError, match=r"points\.n_points: expected >= min_points \(12\), got 10"):
        gt.TrackerGoTrack.PointParams(n_points=10)
    with pytest.raises(InvalidInputError, match=r"recovery\.budget_ms: expected a positive number"):
        gt.TrackerGoTrack.RecoveryParams(budget_ms=0)
    with pytest.raises(InvalidTypeError, match=r"TrackerGoTrack\.Params\.refiner: expected RegisterParams or None"):
        gt.TrackerGoTrack.Params(refiner=gt.PnPParams())
