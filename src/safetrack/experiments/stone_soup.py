"""Stone Soup as an independent peer (the `dev` extra; never a runtime dependency): its
JPDA associators fed the weights of a scan exactly as safetrack's JPDA gets them."""

from __future__ import annotations

import datetime

import numpy as np

_WHEN = datetime.datetime(2026, 1, 1)


def stone_soup_jpda(name: str, weights: np.ndarray, miss: np.ndarray) -> np.ndarray:
    """Stone Soup's marginals (T, D + 1), column 0 the miss, of the associator ``name``
    (``JPDA`` or ``JPDAwithEHM2``) on weights (T, D) and miss weights (T,)."""
    from stonesoup.dataassociator import probability
    from stonesoup.types.detection import Detection
    from stonesoup.types.track import Track

    tracks = [Track() for _ in range(weights.shape[0])]
    detections = [
        Detection(np.array([[float(j)], [0.0]]), timestamp=_WHEN) for j in range(weights.shape[1])
    ]
    hypothesiser = _given(weights, miss, tracks, detections)
    associator = getattr(probability, name)(hypothesiser=hypothesiser)
    found = associator.associate(set(tracks), set(detections), _WHEN)
    beta = np.zeros((len(tracks), len(detections) + 1))
    column = {id(d): 1 + j for j, d in enumerate(detections)}
    for t, track in enumerate(tracks):
        for hypothesis in found[track]:
            beta[t, column[id(hypothesis.measurement)] if hypothesis else 0] = float(
                hypothesis.probability
            )
    return beta


def _given(weights, miss, tracks, detections):
    """A Stone Soup hypothesiser that hands each track its row of weights as they are."""
    from stonesoup.base import Property
    from stonesoup.hypothesiser import Hypothesiser
    from stonesoup.types.detection import MissedDetection
    from stonesoup.types.hypothesis import SingleProbabilityHypothesis
    from stonesoup.types.multihypothesis import MultipleHypothesis
    from stonesoup.types.numeric import Probability
    from stonesoup.types.prediction import GaussianStatePrediction

    class Given(Hypothesiser):
        table: dict = Property(doc="each track's MultipleHypothesis")

        def hypothesise(self, track, detections, timestamp, **kwargs):
            return self.table[track]

    table = {}
    for t, track in enumerate(tracks):
        prediction = GaussianStatePrediction(np.zeros((2, 1)), np.eye(2), timestamp=_WHEN)
        hypotheses = [
            SingleProbabilityHypothesis(
                prediction, MissedDetection(timestamp=_WHEN), Probability(miss[t])
            )
        ]
        for j in np.flatnonzero(weights[t] > 0):
            hypotheses.append(
                SingleProbabilityHypothesis(
                    prediction,
                    detections[j],
                    Probability(weights[t, j]),
                    measurement_prediction=prediction,
                )
            )
        table[track] = MultipleHypothesis(hypotheses)
    return Given(table)
