"""A ``predict`` / ``edge`` run's answers, from what its deployment gives the client.

:func:`client_cues` gathers, once per run, what :func:`~prinet.deploy.instants.answer_instants` takes beside the
server's positions: the classes and the class head's probabilities, the sizes the boxes show at those positions
and the run's size classifier, the crop classifier's reading, the box line per type where the run
answers an empty depth view by it (:mod:`prinet.train.typed_box`), and the covariance of such a view's estimate
along and across its ray where the run's sigma table holds it (``SigmaTable.ray_cov``). :func:`track_answers`
answers the run's queries with them, :func:`frame_answers` each frame itself (what the summary scores).

Shapes: positions (N, 3) m, in frame order
"""

from __future__ import annotations

import numpy as np

from prinet.deploy.instants import Answers, answer_instants, frames_by_sequence
from prinet.geometry.camera import PinholeCamera
from prinet.geometry.se3 import transform_points
from prinet.track import TrackConfig
from prinet.track.classes import Appearance
from prinet.train.size_class import log_size_at

#: What decides a flight's class: its frames' sizes where measured (then the class head), or the class head alone.
CLASS_FROM = ("size", "head")


def client_cues(result, deployment, class_from: str = "size") -> dict:
    """The class and box-line arguments of :func:`answer_instants` for a ``predict`` / ``edge`` run's ``result``:
    the classes, the class head's probabilities, the sizes and the size classifier's posterior, the crop
    classifier's reading (its crops' probabilities and shade cues), the box line per type
    (``deployment.typed_box``, where the run answers so) and the bearing's covariance (``deployment.sigma``,
    where it holds one); ``class_from`` one of :data:`CLASS_FROM` (``size`` needs the run's size classifier,
    ``deployment.size_classifier``: without one the head decides)."""
    if class_from not in CLASS_FROM:
        raise ValueError(f"--class-from: expected one of {list(CLASS_FROM)}, found {class_from!r}")
    by_size = class_from == "size" and result.probs is not None
    size = deployment.size_classifier if by_size else None
    log_size = appearance = None
    crop = deployment.crop_classifier
    if by_size and crop is not None and result.frames:
        crops = np.stack([f.appearance for f in result.frames])
        shade = None if crop.shade is None else np.stack([f.shade for f in result.frames])
        appearance = Appearance(crops, shade, None if shade is None else crop.shade.log_evidence)
    space = deployment.loaded.target_space
    rect_from_lidar = np.reshape(space.rect_from_lidar, (4, 4))
    if size is not None:
        angle = [f.angular_size for f in result.frames]
        log_size = log_size_at(angle, result.positions.reshape(-1, 3), rect_from_lidar)
    box_answer, table = None, deployment.sigma
    typed = deployment.typed_box if result.probs is not None and result.frames else None
    if typed is not None:  # a frame without a LiDAR point: its flight's box line
        camera = PinholeCamera(*space.camera[:4], int(space.camera[4]), int(space.camera[5]))
        centre = np.stack([f.box for f in result.frames])
        size_px = np.array([f.angular_size for f in result.frames]) * np.sqrt(camera.fx * camera.fy)
        times = np.array([f.t for f in result.frames], np.float64)

        def box_answer(rows, positions, class_ids, seen, cumulative: bool) -> tuple[np.ndarray, np.ndarray]:
            depth = transform_points(rect_from_lidar, positions)[:, 2]
            groups = np.zeros(len(rows), np.int64)  # one flight
            shift, line_var = typed.flight_line(
                groups, times[rows], seen, class_ids, size_px[rows], depth, cumulative
            )
            e = ~seen
            line_var = None if line_var is None else line_var[e]
            rect = typed.centre_position(centre[rows][e], size_px[rows][e], class_ids[e], camera, shift[e])
            answer = typed.towards(positions[e], rect, rect_from_lidar, line_var)
            return answer, typed.radial_scale(line_var, len(answer))

    return {
        "probs": result.probs,
        "classes": deployment.classes,
        "log_size": log_size,
        "posterior": None if size is None else size.posterior,
        "appearance": appearance,
        "box_answer": box_answer,
        "bearing": table.ray_cov if table.ray is not None else None,
    }


def track_answers(
    result, queries, deployment, cues: dict, mode: str = "smooth", motion: str = "cv"
) -> Answers:
    """:func:`answer_instants` of a ``predict`` / ``edge`` run: ``result`` (its ``RunResult``), ``queries`` (its
    ``Queries``), the run's prior (``deployment.sigma``) and its ``cues`` (:func:`client_cues`)."""
    table = deployment.sigma
    prior = (np.asarray(table.prior_m, np.float64), np.asarray(table.prior_sigma_m, np.float64))
    config = TrackConfig(motion=motion)
    return answer_instants(
        result.frames, result.positions, result.sigma, queries.times, mode, config, prior, **cues
    )


def frame_answers(result, cues: dict, mode: str = "smooth") -> np.ndarray:
    """What the client answers at each frame of a ``predict`` / ``edge`` run (N, 3), in frame order: the server's
    answer, except where the frame's depth view is empty and the run answers it by its flight's box line
    (``cues``, :func:`client_cues`), under the class ``mode`` decides for it (:func:`answer_instants`)."""
    if cues["box_answer"] is None or not result.empty.any():
        return result.positions
    mode = "causal" if mode == "causal" else "none"  # smooth decides a flight's class as none does
    answers = answer_instants(result.frames, result.positions, result.sigma, None, mode, **cues)
    out = np.empty((len(result.frames), 3))
    out[np.concatenate(list(frames_by_sequence(result.frames).values()))] = answers.frame_position
    return out


__all__ = ["CLASS_FROM", "client_cues", "frame_answers", "track_answers"]
