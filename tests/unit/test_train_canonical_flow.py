"""The flow term on poses (avatar.train.pose_flow.PairFlow) on a tiny two-bone arm the test makes."""

import numpy as np
import pytest
import torch

from avatar.body.lbs import lbs
from avatar.labels.residual import ResidualFlow
from avatar.render.mesh import render_mesh
from avatar.train.losses import rendered_flow
from avatar.train.pose_flow import PLAIN_FLOW, PairFlow
from tests.helpers.meshes import tube

H = W = 96
TRUE_ELBOW = (0.15, 0.35)  # radians about the camera axis at frames t-1 and t


@pytest.fixture(scope="module")
def arm():
    verts, faces, colours = tube()
    # Two joints: the shoulder at the left end, the elbow in the middle; soft skin weights across the elbow.
    rest_joints = torch.tensor([[-0.3, 0.0, 0.0], [0.0, 0.0, 0.0]])
    w_elbow = torch.sigmoid(verts[:, 0] / 0.02)
    weights = torch.stack([1 - w_elbow, w_elbow], -1)
    K = torch.tensor([[250.0, 0, W / 2], [0, 250.0, H / 2], [0, 0, 1]]).expand(2, 3, 3)
    w2c = torch.eye(4).expand(2, 4, 4).clone()
    w2c[:, 2, 3] = 2.0  # the arm 2 m in front of the camera, in the image plane

    def posed(elbow):  # elbow [2] radians about z at frames t-1, t -> [2,N,3]
        rot = torch.zeros(2, 2, 3)
        rot = rot.index_put((torch.arange(2), torch.ones(2, dtype=torch.long), torch.full((2,), 2)), elbow)
        return lbs(verts, weights, rot, torch.zeros(2, 3), rest_joints, [-1, 0])

    truth = posed(torch.tensor(TRUE_ELBOW))
    out = render_mesh(truth, faces, K, w2c, H, W, attrs={"rgb": colours})
    images = (out["rgb"] * out["mask"][..., None]).clamp(0, 1)  # [2,H,W,3] over black
    return {"faces": faces, "K": K, "w2c": w2c, "posed": posed, "truth": truth, "images": images,
            "masks": out["mask"]}


class ExactFlow:
    """A stand-in estimator that knows the true flows of the pair (t-1, t): residual_batch returns the
    true flow between its images (forward from `first`, else backward) minus W."""

    def __init__(self, first, forward, backward):
        self.first, self.forward, self.backward = first, forward, backward  # [1,H,W,3], [1,H,W,2] twice

    def residual_batch(self, a, b, w):
        return (self.forward if torch.equal(a, self.first) else self.backward) - w


def exact_flow(arm) -> ExactFlow:
    t0, t1 = arm["truth"][:1], arm["truth"][1:]
    K, w2c = arm["K"], arm["w2c"]
    forward = rendered_flow(t0, t1, arm["faces"], K[:1], K[1:], w2c[:1], w2c[1:], H, W)
    backward = rendered_flow(t1, t0, arm["faces"], K[1:], K[:1], w2c[1:], w2c[:1], H, W)
    return ExactFlow(arm["images"][:1], forward, backward)


def term(arm, flow: PairFlow, error: float, frame: int = 1):
    """The flow term and its gradient along the elbow angle of `frame` (0: t-1, 1: t), that angle off by `error` rad."""
    d = torch.tensor(float(error), requires_grad=True)
    elbow = torch.tensor(TRUE_ELBOW) + d * torch.eye(2)[frame]
    posed = arm["posed"](elbow)
    flow.update_visibility(posed, arm["faces"], arm["K"], arm["w2c"])
    K, w2c = arm["K"], arm["w2c"]
    loss = flow.loss(flow.batch(0, 0, 0), posed[:1], posed[1:], K[:1], K[1:], w2c[:1], w2c[1:])
    loss.backward()
    return loss.item(), d.grad.item()


def test_flow_term_is_zero_at_the_truth_and_pulls_a_wrong_elbow_back(arm):
    exact = exact_flow(arm)
    assert exact.forward[0][arm["masks"][0] > 0.5].norm(dim=-1).max() > 5  # the elbow's turn moves the forearm by pixels
    flow = PairFlow(np.array([4, 5]), arm["images"], arm["masks"], exact)
    assert flow.pairs.tolist() == [[0, 1]]
    assert flow.usable[0, ..., 0][arm["masks"][0] > 0.5].mean() > 0.9  # the true flows are consistent
    at_truth, _ = term(arm, flow, 0.0)
    for frame in (0, 1):  # either frame's error changes the relative motion the flow sees
        for error in (-0.1, -0.003, 0.003, 0.1):  # 6 and 0.17 degrees: the L1 term's minimum is at the truth
            loss, grad = term(arm, flow, error, frame)
            assert np.sign(grad) == np.sign(error), (frame, error, grad)  # descent turns it back
            if abs(error) == 0.1:  # zero at the truth, up to the bilinear sampling of the flow map at the vertices
                assert at_truth < 0.01 * loss, (at_truth, loss)


def test_flow_from_the_images_pulls_a_wrong_elbow_back(arm):
    """With the flow estimated from the rendered images (OpenCV DIS, as fit_canonical does without WAFT)
    the gradient still turns errors of 3 and 6 degrees back, and the truth costs less."""
    flow = PairFlow(np.array([0, 1]), arm["images"], arm["masks"], ResidualFlow("opencv_dis", **PLAIN_FLOW))
    at_truth, _ = term(arm, flow, 0.0)
    for error in (-0.1, -0.05, 0.05, 0.1):
        loss, grad = term(arm, flow, error)
        assert np.sign(grad) == np.sign(error) and loss > at_truth, (error, loss, at_truth, grad)


def test_no_consecutive_frames_no_pairs_no_term(arm):
    flow = PairFlow(np.array([0, 2]), arm["images"], arm["masks"], exact_flow(arm))
    assert len(flow) == 0
    assert term(arm, flow, 0.1) == (0.0, 0.0)
