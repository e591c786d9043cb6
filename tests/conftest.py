"""Suite-wide: the suite never depends on what this machine has fetched.

``fake_store`` installs a stand-in for the fetched real-image detector: an ONNX graph
with the TF Object Detection API's interface (uint8 image_tensor -> boxes, scores,
classes, count) whose answer is fixed, in a model store as `models fetch` leaves it.

The shipped model fuses a real-image detector that `escort-robot models fetch` puts in
the model store; whether a machine has run that must not change what a test sees. Every
test therefore starts with an empty store (ESCORT_ROBOT_MODELS), so the dense head runs
alone, unless it asks for the real store with the ``fetched_models`` fixture (skipped
where nothing was fetched) or installs a fake detector (tests/perception/conftest.py).
``fetched_network`` checks one fetched network against the catalogue.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import onnx
import pytest
from onnx import TensorProto, helper, numpy_helper

from escort_robot.perception.supply import (
    CATALOGUE,
    ONNX_FILE,
    SOURCE_FILE,
    STORE_ENV,
    is_fetched,
    sha256_of,
    store_dir,
)

_REAL_STORE = store_dir()


@pytest.fixture(autouse=True)
def _empty_model_store(tmp_path_factory: pytest.TempPathFactory, monkeypatch) -> None:
    monkeypatch.setenv(STORE_ENV, str(tmp_path_factory.getbasetemp() / "empty-model-store"))


@pytest.fixture
def fetched_models(monkeypatch) -> Path:
    """The machine's real model store, with the real-image detector in it (else skip)."""
    if not is_fetched("ssdlite-person", _REAL_STORE):
        pytest.skip("the real-image detector is not fetched (escort-robot models fetch)")
    monkeypatch.setenv(STORE_ENV, str(_REAL_STORE))
    return _REAL_STORE


@pytest.fixture
def fetched_network():
    """``check(name)``: the machine's real model store holds the network ``name`` (else
    the test is skipped), fetched from the catalogue's archive and member, its ONNX
    graph matching TensorFlow within 1e-3; returns the store."""

    def check(name: str) -> Path:
        if not is_fetched(name, _REAL_STORE):
            pytest.skip(f"{name} is not fetched (escort-robot models fetch {name})")
        source = json.loads((_REAL_STORE / name / SOURCE_FILE).read_text())
        up = CATALOGUE[name]
        assert source["archive_sha256"] == up.archive_sha256
        assert source["member_sha256"] == up.member_sha256
        parity = source["parity"]
        assert max(parity["max_abs_scores"], parity["max_abs_boxes"]) <= 1e-3
        return _REAL_STORE

    return check


def fake_ssd_graph(
    path: Path, boxes_yxyx: list[list[float]], scores: list[float], classes: list[float]
) -> Path:
    """Outputs the given detections whatever the image (its pixels only feed a Shape)."""
    k = len(scores)
    consts = {
        "boxes": np.array([boxes_yxyx], dtype=np.float32).reshape(1, k, 4),
        "scores": np.array([scores], dtype=np.float32).reshape(1, k),
        "classes": np.array([classes], dtype=np.float32).reshape(1, k),
        "num": np.array([float(k)], dtype=np.float32),
    }
    nodes = [helper.make_node("Shape", ["image_tensor:0"], ["shape"])]
    names = {
        "boxes": "detection_boxes:0",
        "scores": "detection_scores:0",
        "classes": "detection_classes:0",
        "num": "num_detections:0",
    }
    inits = []
    for key, value in consts.items():
        inits.append(numpy_helper.from_array(value, name=f"c_{key}"))
        nodes.append(helper.make_node("Identity", [f"c_{key}"], [names[key]]))
    graph = helper.make_graph(
        nodes,
        "fake_ssd",
        [helper.make_tensor_value_info("image_tensor:0", TensorProto.UINT8, [1, None, None, 3])],
        [
            helper.make_tensor_value_info(names["boxes"], TensorProto.FLOAT, [1, k, 4]),
            helper.make_tensor_value_info(names["scores"], TensorProto.FLOAT, [1, k]),
            helper.make_tensor_value_info(names["classes"], TensorProto.FLOAT, [1, k]),
            helper.make_tensor_value_info(names["num"], TensorProto.FLOAT, [1]),
        ],
        initializer=inits,
    )
    model = helper.make_model(graph, opset_imports=[helper.make_opsetid("", 17)])
    model.ir_version = 8
    onnx.save(model, str(path))
    return path


def install_fake(
    store: Path,
    boxes_yxyx: list[list[float]],
    scores: list[float],
    classes: list[float] | None = None,
    name: str = "ssdlite-person",
) -> Path:
    """The fake graph in ``store/name`` with a source.json, as a fetch leaves it."""
    folder = store / name
    folder.mkdir(parents=True, exist_ok=True)
    onnx_path = fake_ssd_graph(
        folder / ONNX_FILE, boxes_yxyx, scores, classes or [1.0] * len(scores)
    )
    (folder / SOURCE_FILE).write_text(
        json.dumps({"name": name, "onnx_sha256": sha256_of(onnx_path)})
    )
    return onnx_path


@pytest.fixture
def fake_store(tmp_path: Path, monkeypatch: pytest.MonkeyPatch):
    """A model store (ESCORT_ROBOT_MODELS) and a function that installs a fake detector."""
    store = tmp_path / "store"
    monkeypatch.setenv("ESCORT_ROBOT_MODELS", str(store))

    def install(
        boxes_yxyx: list[list[float]], scores: list[float], classes: list[float] | None = None
    ) -> Path:
        return install_fake(store, boxes_yxyx, scores, classes)

    return install
