"""Evaluation reports: per-action plots on a scale shared across models, and the chart of models side by side."""

from __future__ import annotations

import pytest

from hdt_service.eval import report
from hdt_service.eval.h36m import ActionScore, EvalResult


def _result(p1: dict[str, float]) -> EvalResult:
    per_action = {a: ActionScore(p1_mm=v, p2_mm=v / 2, n_mpjpe_mm=v, mpjve_mm=1.0, frames=10) for a, v in p1.items()}
    mean = {"p1_mm": sum(p1.values()) / len(p1), "p2_mm": sum(p1.values()) / len(p1) / 2, "n_mpjpe_mm": 0.0,
            "mpjve_mm": 1.0}  # fmt: skip
    return EvalResult(per_action, mean)


def test_the_shared_axis_top_fits_the_worst_bar_of_every_model() -> None:
    good, bad = _result({"Walk": 30.0, "Sit": 20.0}), _result({"Walk": 80.0, "Sit": 40.0})
    assert report.axis_top_mm([good, bad]) == pytest.approx(1.25 * 80.0)
    assert report.axis_top_mm([good]) == pytest.approx(1.25 * 30.0)


def _record_charts(monkeypatch) -> list[dict]:
    """Every chart drawn from now on, as its arguments (and still drawn)."""
    charts: list[dict] = []
    draw = report._bar_chart

    def recording(names, series, path, title, ymax):
        charts.append({"names": names, "series": series, "ymax": ymax})
        draw(names, series, path, title, ymax)

    monkeypatch.setattr(report, "_bar_chart", recording)
    return charts


def test_per_action_plots_given_one_top_share_their_y_scale(tmp_path, monkeypatch) -> None:
    charts = _record_charts(monkeypatch)
    results = [_result({"Walk": 30.0}), _result({"Walk": 80.0})]
    top = report.axis_top_mm(results)
    for i, r in enumerate(results):
        report.write_report(r, tmp_path / str(i), ymax=top)
        assert (tmp_path / str(i) / "per_action.png").stat().st_size > 0
    assert [c["ymax"] for c in charts] == [top, top]


def test_the_chart_of_models_has_one_bar_per_model_and_action(tmp_path, monkeypatch) -> None:
    charts = _record_charts(monkeypatch)
    report.plot_models({"a": _result({"Walk": 30.0, "Sit": 20.0}), "b": _result({"Walk": 80.0, "Sit": 40.0})},
                       tmp_path / "models.png")  # fmt: skip
    assert charts[0]["names"] == ["Walk", "Sit", "mean"]
    assert charts[0]["series"] == {"a": [30.0, 20.0, 25.0], "b": [80.0, 40.0, 60.0]}
    assert (tmp_path / "models.png").stat().st_size > 0


def test_models_scored_on_different_actions_are_refused() -> None:
    with pytest.raises(ValueError, match="different actions"):
        report.plot_models({"a": _result({"Walk": 30.0}), "b": _result({"Sit": 80.0})}, None)  # type: ignore[arg-type]
