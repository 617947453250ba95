"""Every REST method of `Client` against a real server, and the `ApiError` it raises."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
from conftest import EXAMPLES, trajectory

from handover_client import (
    ApiError,
    Client,
    FitFailed,
    Model,
    Nominated,
    Readiness,
    Report,
    TrainingSet,
)

# Small and quick: the fits below take about a second.
QUICK_FIT = {"fit": {"max_points": 60, "hyper_points": 30, "starts": 1, "max_iter": 10}, "calibrate": False}


@pytest.fixture
def client(server) -> Client:
    with Client(server.url) as c:
        yield c


def test_ops_endpoints(client: Client) -> None:
    assert client.health() == {"status": "ok"}
    ready = client.ready()
    assert isinstance(ready, Readiness)
    assert ready.status == "ready" and ready.models["ready"] >= 1
    assert "handover_" in client.metrics()
    assert client.openapi().startswith("openapi: 3.1.0")


def test_training_sets_upload_from_dict_json_and_csv_files(client: Client, train_json: dict) -> None:
    from_dict = client.upload_training_set(train_json, name="from-dict")
    assert isinstance(from_dict, TrainingSet)
    assert (from_dict.name, from_dict.trajectories, from_dict.samples) == ("from-dict", 15, 6480)
    assert [c.label for c in from_dict.conditions] == ["b-r", "b-u", "b-l"]
    from_file = client.upload_training_set(EXAMPLES / "train.json")
    assert from_file.name == "synthetic-handovers-seed-1" and from_file.samples == 6480
    from_csv = client.upload_training_set(str(EXAMPLES / "train.csv"), name="small")
    assert (from_csv.name, from_csv.trajectories) == ("small", 6)
    assert 59 < from_csv.conditions[0].median_rate_hz < 61

    listed = {t.id for t in client.training_sets()}
    assert {from_dict.id, from_file.id, from_csv.id} <= listed
    assert client.training_set(from_csv.id) == from_csv

    first = client.trajectory(from_dict.id, 0)
    assert (first.condition, first.index, first.training_set) == ("b-r", 0, from_dict.id)
    assert len(first.samples) == 457
    expected = train_json["conditions"][0]["trajectories"][0]["samples"][0]
    assert first.samples[0].t == pytest.approx(expected["t"])
    assert list(first.samples[0].position) == pytest.approx(expected["position"])
    # Index 5 is the first trajectory of the second condition.
    assert client.trajectory(from_dict.id, 5).condition == "b-u"

    client.delete_training_set(from_dict.id)
    with pytest.raises(ApiError) as gone:
        client.training_set(from_dict.id)
    assert (gone.value.status, gone.value.kind) == (404, "not-found")


def test_upload_trajectories_from_arrays(client: Client, train_json: dict) -> None:
    conditions = {}
    for condition in train_json["conditions"][:2]:
        conditions[condition["label"]] = [
            {
                "id": f"{condition['label']}-{j}",
                "t": [s["t"] for s in tr["samples"]],
                "position": [s["position"] for s in tr["samples"]],
                "orientation": [s["orientation"] for s in tr["samples"]],
            }
            for j, tr in enumerate(condition["trajectories"][:2])
        ]
    stored = client.upload_trajectories(conditions, name="arrays")
    assert (stored.name, stored.trajectories) == ("arrays", 4)
    assert client.trajectory(stored.id, 3).id == "b-u-1"


def test_array_shapes_are_checked_before_sending(client: Client) -> None:
    with pytest.raises(
        ValueError, match=r"condition 'a', trajectory 0: t, position and orientation must have one row"
    ):
        client.upload_trajectories(
            {"a": [{"t": [0, 1], "position": [[0, 0, 0]], "orientation": [[1, 0, 0, 0]] * 2}]}
        )
    with pytest.raises(ValueError, match=r"sample 1: orientation \[w, x, y, z\] must have 4 numbers"):
        client.upload_trajectories(
            {"a": [{"t": [0, 1], "position": [[0, 0, 0]] * 2, "orientation": [[1, 0, 0, 0], [1, 0, 0]]}]}
        )


def test_validation_errors_carry_every_field(client: Client, train_json: dict) -> None:
    bad = json.loads(json.dumps(train_json))
    bad["conditions"][0]["trajectories"][1]["samples"][2]["orientation"] = [2.0, 0.0, 0.0, 0.0]
    with pytest.raises(ApiError) as caught:
        client.upload_training_set(bad)
    e = caught.value
    assert (e.status, e.type, e.title) == (422, "urn:handover:problem:validation", "Unprocessable Entity")
    assert e.kind == "validation" and "1 problem" in e.detail
    assert [x.pointer for x in e.errors] == ["/conditions/0/trajectories/1/samples/2/orientation"]
    assert "norm 2" in e.errors[0].detail


def test_csv_errors_name_the_line(client: Client, tmp_path: Path) -> None:
    csv = (EXAMPLES / "train.csv").read_text().splitlines()
    fields = csv[3].split(",")
    fields[3] = "not-a-number"
    csv[3] = ",".join(fields)
    path = tmp_path / "bad.csv"
    path.write_text("\n".join(csv) + "\n")
    with pytest.raises(ApiError) as caught:
        client.upload_training_set(path)
    assert caught.value.status in (400, 422)
    assert any(err.line == 4 for err in caught.value.errors), caught.value.errors


def test_fit_waits_with_progress_then_evaluate_predict_export_import_delete(
    client: Client, train_json: dict, tmp_path: Path
) -> None:
    stored = client.upload_training_set(EXAMPLES / "train.csv", name="small")
    seen: list[Model] = []
    model = client.fit(stored, name="quick", options=QUICK_FIT, progress=seen.append, poll_s=0.1)
    assert model.status == "ready" and model.name == "quick" and model.training_set == stored.id
    assert seen[0].status in ("queued", "fitting", "ready") and seen[-1].status == "ready"
    assert all(0 <= m.progress <= 1 for m in seen)
    assert model.labels == ["b-r", "b-u"]
    assert model.id in {m.id for m in client.models()}
    assert client.model(model.id) == model

    report = client.evaluate(model.id, EXAMPLES / "train.csv")
    assert isinstance(report, Report)
    assert report.n_test == 6 and 0 <= report.accuracy <= 1
    assert [c.label for c in report.per_condition] == ["b-r", "b-u"]
    overridden = client.evaluate(model.id, EXAMPLES / "train.csv", theta_nom=0.99, warmup=5)
    assert overridden.settings["thresholds"]["theta_nom"] == 0.99
    assert overridden.settings["thresholds"]["warmup"] == 5

    exported = client.export_model(model.id, path=tmp_path / "quick.model.json")
    assert exported["format_version"] == 1
    assert json.loads((tmp_path / "quick.model.json").read_text()) == exported
    copy = client.import_model(exported, name="copy")
    assert (copy.status, copy.name, copy.training_set) == ("ready", "copy", None)
    from_file = client.import_model(tmp_path / "quick.model.json")
    assert from_file.status == "ready" and from_file.id != copy.id

    for m in (model, copy, from_file):
        client.delete_model(m.id)
    with pytest.raises(ApiError) as gone:
        client.model(model.id)
    assert gone.value.kind == "not-found"


def test_fit_without_waiting_and_a_timed_out_wait(client: Client) -> None:
    stored = client.upload_training_set(EXAMPLES / "train.json")
    queued = client.fit(stored.id, options={"fit": {"max_points": 400}, "calibrate": True}, wait=False)
    # The 202 body is read after the fit is handed to the queue, so a free worker may have
    # started it already (openapi.yaml says `queued`).
    assert queued.status in ("queued", "fitting") and not queued.finished
    with pytest.raises(ApiError) as not_ready:
        client.export_model(queued.id)
    assert (not_ready.value.status, not_ready.value.kind) == (409, "model-not-ready")
    with pytest.raises(TimeoutError, match=queued.id):
        client.wait(queued.id, timeout_s=0)
    client.delete_model(queued.id)


def test_invalid_fit_options_are_refused_before_queueing(client: Client, train_json: dict) -> None:
    stored = client.upload_training_set(train_json)
    with pytest.raises(ApiError) as refused:
        client.fit(stored.id, options={"fit": {"max_points": 1}})
    assert refused.value.status == 422
    assert any(e.pointer.endswith("max_points") for e in refused.value.errors), refused.value.errors


def test_a_fit_interrupted_by_a_restart_raises_fit_failed(start_server) -> None:
    first = start_server()
    with Client(first.url) as client:
        stored = client.upload_training_set(EXAMPLES / "train.json")
        running = client.fit(stored, options={"fit": {"max_points": 800}}, wait=False)
    first.stop()  # queued and running fits are marked interrupted
    second = start_server(models_dir=first.models_dir)
    with Client(second.url) as client, pytest.raises(FitFailed) as failed:
        client.wait(running.id, timeout_s=10)
    assert failed.value.model.id == running.id
    assert failed.value.model.status == "interrupted" and failed.value.model.error
    assert "ended interrupted" in str(failed.value)


def test_predict_nominates_from_part_of_a_trajectory(client: Client, train_json: dict) -> None:
    samples = trajectory(train_json, 1)
    result = client.predict("demo", samples[: len(samples) * 6 // 10])
    assert result.state.nominated == "b-u"
    assert result.state.step == len(samples) * 6 // 10
    nominations = [e for e in result.events if isinstance(e, Nominated)]
    assert [n.condition for n in nominations] == ["b-u"]
    assert result.prediction is not None and result.prediction.condition == "b-u"
    assert result.prediction.final_pose_source in ("regression", "rollout")
    assert len(result.prediction.poses) == result.prediction.horizon_steps
    # Too few samples to nominate: no prediction.
    early = client.predict("demo", samples[:3])
    assert early.prediction is None and early.state.nominated is None
    with pytest.raises(TypeError, match="theta_nm"):
        client.predict("demo", samples[:3], theta_nm=0.5)


def test_problem_documents_of_every_kind_are_api_errors(client: Client) -> None:
    with pytest.raises(ApiError) as unknown_model:
        client.predict("nope", [(0.0, [0, 0, 1], [1, 0, 0, 0])])
    assert (unknown_model.value.status, unknown_model.value.kind) == (404, "not-found")
    with pytest.raises(ApiError) as empty:
        client.predict("demo", [])
    assert empty.value.status == 422 and empty.value.errors[0].pointer == "/samples"
    with pytest.raises(ApiError) as not_a_model:
        client.import_model({"colour": "red"})
    assert (not_a_model.value.status, not_a_model.value.kind) == (400, "invalid-model")
    with pytest.raises(ApiError) as bad_index:
        client.trajectory(client.upload_training_set(EXAMPLES / "train.csv").id, 99)
    assert bad_index.value.status == 404


def test_tokens_are_sent_when_given(start_server) -> None:
    server = start_server("--api-token", "s3cret-token-0123456789", "--auth-reads")
    with Client(server.url) as anonymous:
        with pytest.raises(ApiError) as refused:
            anonymous.models()
        assert (refused.value.status, refused.value.kind) == (401, "unauthorized")
        with pytest.raises(ApiError) as stream_refused:
            anonymous.stream("demo")
        assert stream_refused.value.status == 401
    with Client(server.url, token="s3cret-token-0123456789") as authorised:
        assert "demo" in {m.id for m in authorised.models()}
        with authorised.stream("demo") as session:
            assert session.session.model == "demo"
