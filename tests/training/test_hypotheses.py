"""The multi-hypothesis head (``rect_cossin_mh``): its loss, the score targets' proxy of
the rectangle metric, and starting it from a trained one-rectangle model."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from fvitgrasp.geometry.metric import grasp_success
from fvitgrasp.geometry.rects import GraspRects
from fvitgrasp.models.encoding import HYPOTHESES, decode_outputs, encode_targets, split_hypotheses
from fvitgrasp.training.module import RELAXED_WTA, GraspLitModule, rect_metric_hits

pytestmark = pytest.mark.usefixtures("one_torch_thread")

SIZE = (192, 192)
POSITIVES = [[96, 96, 0.3, 40, 14], [50, 50, 1.2, 30, 14]]


def _enc(rows) -> torch.Tensor:
    return torch.as_tensor(encode_targets(GraspRects(rows), "rect_cossin", SIZE))


@pytest.mark.parametrize("row", [
    [96, 96, 0.3, 40, 14],                                   # a positive itself
    [52, 48, 1.25, 30, 14],                                  # near the second positive
    [96, 106, 0.3, 40, 14],                                  # 10 px across a 14 px jaw
    [96, 96, 0.3 + math.radians(40), 40, 14],                # 40 degrees off
    [96 + 6 * math.cos(0.3), 96 + 6 * math.sin(0.3), 0.3, 40, 14],  # 6 px along the closing axis
    [150, 150, 0.3, 40, 14],                                 # elsewhere
])
def test_the_score_targets_agree_with_the_rectangle_metric(row):
    hit = rect_metric_hits(_enc([row])[None], _enc(POSITIVES)[None], torch.ones(1, 2, dtype=torch.bool))
    assert bool(hit[0, 0]) == bool(grasp_success(GraspRects([row]), GraspRects(POSITIVES))[0])


def test_a_masked_target_counts_for_no_hypothesis():
    hit = rect_metric_hits(_enc([POSITIVES[1]])[None], _enc(POSITIVES)[None], torch.tensor([[True, False]]))
    assert not bool(hit[0, 0])


def _outputs(rows, scores) -> torch.Tensor:
    return torch.cat([_enc(rows).reshape(1, -1), torch.tensor([scores], dtype=torch.float32)], dim=1)


def test_the_winner_takes_the_regression_and_the_score_learns_which_hypothesis_hits(monkeypatch):
    import fvitgrasp.training.module as module_code

    module = GraspLitModule("fvit_grasp_tiny", "rect_cossin_mh", img_size=64)
    rows = [[150, 150, 0.3, 40, 14], [20, 170, -1.0, 40, 14], [96, 98, 0.3, 40, 14], [150, 20, 1.0, 40, 14]]
    targets = torch.zeros(1, 5, 6)
    targets[0, :2] = _enc(POSITIVES)
    mask = torch.tensor([[True, True, False, False, False]])
    winner = 2  # 2 px from the first positive

    def gradients(relaxed: float):
        monkeypatch.setattr(module_code, "RELAXED_WTA", relaxed)
        out = _outputs(rows[:HYPOTHESES], [0.0] * HYPOTHESES).requires_grad_(True)
        loss = module._hypotheses_loss(out, targets, mask)
        loss.backward()
        return loss.detach(), *split_hypotheses(out.grad)

    _, strict, strict_scores = gradients(0.0)
    pull = strict.abs().sum(dim=2)[0]
    assert pull[winner] > 0 and all(pull[k] == 0 for k in range(HYPOTHESES) if k != winner)
    loss, relaxed, scores = gradients(RELAXED_WTA)
    assert all(relaxed[0, k].abs().sum() > 0 for k in range(HYPOTHESES))  # none is left behind
    assert scores[0, winner] < 0  # its score is pushed up (a hit) ...
    assert all(scores[0, k] > 0 for k in range(HYPOTHESES) if k != winner)  # ... the others' down
    torch.testing.assert_close(scores, strict_scores)
    exact = _outputs([rows[0], rows[1], POSITIVES[0], rows[3]][:HYPOTHESES], [0.0] * HYPOTHESES)
    assert module._hypotheses_loss(exact, targets, mask) < loss


def test_images_without_a_target_add_nothing():
    module = GraspLitModule("fvit_grasp_tiny", "rect_cossin_mh", img_size=64)
    out = torch.randn(2, HYPOTHESES * 7, requires_grad=True)
    targets = torch.zeros(2, 3, 6)
    mask = torch.zeros(2, 3, dtype=torch.bool)
    loss = module._hypotheses_loss(out, targets, mask)
    loss.backward()
    assert float(loss.detach()) == 0.0 and torch.count_nonzero(out.grad) == 0


def test_hypotheses_start_from_the_one_rectangle_model_turned_about_its_angle():
    from fvitgrasp.training.trainer import init_hypotheses_from

    torch.manual_seed(0)
    single = GraspLitModule("fvit_grasp_tiny", "rect_cossin", img_size=64).model.eval()
    multi = GraspLitModule("fvit_grasp_tiny", "rect_cossin_mh", img_size=64).model.eval()
    init_hypotheses_from(multi, single, noise=0.0)
    x = torch.randn(3, 3, 64, 64)
    with torch.no_grad():
        one = decode_outputs(single(x), "rect_cossin", (64, 64)).array
        rects, scores = split_hypotheses(multi(x))
    assert torch.count_nonzero(scores) == 0
    for k in range(HYPOTHESES):
        got = decode_outputs(rects[:, k], "rect_cossin", (64, 64)).array
        np.testing.assert_allclose(got[:, [0, 1, 3, 4]], one[:, [0, 1, 3, 4]], atol=1e-4)
        turn = (got[:, 2] - one[:, 2] - k * math.pi / HYPOTHESES + math.pi / 2) % math.pi - math.pi / 2
        np.testing.assert_allclose(turn, 0.0, atol=1e-4)


@pytest.mark.parametrize("loss", ["smooth_l1", "mse"])
def test_the_nearest_positive_loss_is_the_loss_against_the_closest_valid_target(loss):
    """The one-rectangle loss of ``--positive nearest``, which shares its per-target loss
    with the hypotheses' one: padding never counts, and images without a target add nothing."""
    module = GraspLitModule("fvit_grasp_tiny", "rect_cossin", img_size=64, loss=loss)
    pred = _enc([[96, 96, 0.3, 40, 14], [30, 30, 0.0, 20, 10]])
    targets = torch.zeros(2, 3, 6)
    targets[0, 0] = _enc([[150, 150, 1.0, 40, 14]])[0]
    targets[0, 1] = _enc([[97, 96, 0.3, 40, 14]])[0]  # the nearest
    targets[0, 2] = pred[0]                               # identical, but padding
    mask = torch.tensor([[True, True, False], [False, False, False]])
    got = module._nearest_loss(pred, targets, mask)
    expected = module._loss(pred[:1], targets[0, 1][None])
    torch.testing.assert_close(got, expected)
    assert float(got) > 0
