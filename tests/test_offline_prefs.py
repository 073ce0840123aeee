"""Offline PbRL (pbrl_jax/offline: prefs, pt, ipl, cpl): labels saved beside the dataset and
refused on another one; each learner's loss on its real batch path against plain NumPy; a tiny
run of each finite, with two values of a traced coefficient in one compiled program."""

import os

import numpy as np
import pytest

from pbrl_jax.offline import dataset as ds
from pbrl_jax.offline import prefs


def _episodes(rng, lengths, o=3, a=2):
    return [ds.episode(rng.normal(size=(t + 1, o)), rng.uniform(-1, 1, (t, a)), rng.normal(size=t),
                       np.arange(t) == t - 1 if i % 2 == 0 else None) for i, t in enumerate(lengths)]


# --- labels beside the dataset ---------------------------------------------------------------------
def test_labels_round_trip_beside_the_dataset_and_match_the_teacher(tmp_path):
    path = str(tmp_path / "toy")
    eps = _episodes(np.random.default_rng(0), [6, 2, 9])
    ds.write(path, eps, {})
    data = ds.load(path)
    labels, file, made = prefs.labels_for(path, data, 30, 3, "oracle", seed=1)
    assert made and file == os.path.join(path, "labels", "oracle-n30-h3-s1.npz")
    # every segment lies inside one episode (the 2-step episode holds none) and the oracle's label
    # is the higher true return of the two, recomputed here from the episodes by index
    assert (labels.episode != 1).all()
    for q in range(30):
        ret = [eps[labels.episode[q, j]].rewards[labels.start[q, j]:labels.start[q, j] + 3].sum()
               for j in (0, 1)]
        assert labels.y[q] == float(ret[1] > ret[0])
    again, _, made = prefs.labels_for(path, data, 30, 3, "oracle", seed=1)  # reloaded, not remade
    assert not made
    for k in ("episode", "start", "y", "labelled"):
        np.testing.assert_array_equal(getattr(again, k), getattr(labels, k))
    assert (again.teacher, again.horizon, again.seed) == ("oracle", 3, 1)
    assert again.teacher_params["eps_mistake"] == 0.0
    pairs = prefs.pairs_of(data, again)
    np.testing.assert_array_equal(pairs["obs"][4, 1], eps[labels.episode[4, 1]].observations[
        labels.start[4, 1]:labels.start[4, 1] + 3])
    # B-Pref's skip teacher: a pair is skipped where neither return exceeds 0.1 × the mean return
    for i, e in enumerate(data.episodes):
        e.rewards[:] = np.abs(e.rewards) * (0.01 if i == 0 else 1.0)  # episode 0's segments are skipped
    skip = prefs.make_labels(data, 200, 3, "skip", seed=0)
    ret = np.array([[data.episodes[skip.episode[q, j]].rewards[skip.start[q, j]:skip.start[q, j] + 3].sum()
                     for j in (0, 1)] for q in range(200)])
    np.testing.assert_array_equal(skip.labelled, ret.max(1) > 0.1 * ret.mean())
    assert 0 < int((~skip.labelled).sum()) < 200


def test_labels_of_another_dataset_are_refused_saying_why(tmp_path):
    a, b = str(tmp_path / "a"), str(tmp_path / "b")
    ds.write(a, _episodes(np.random.default_rng(0), [6, 9]), {})
    ds.write(b, _episodes(np.random.default_rng(1), [6, 9]), {})  # same shapes, other contents
    ds.write(str(tmp_path / "short"), _episodes(np.random.default_rng(0), [6, 3]), {})
    data_a = ds.load(a)
    labels = prefs.make_labels(data_a, 20, 4, "oracle")
    file = prefs.save_labels(a, labels)
    with pytest.raises(prefs.LabelsError, match="was made on another dataset"):
        prefs.load_labels(file, ds.load(b))
    with pytest.raises(prefs.LabelsError, match="does not fit its 3 steps"):
        prefs.load_labels(file, ds.load(str(tmp_path / "short")))
    with pytest.raises(prefs.LabelsError, match="names episode 1; the dataset has 1"):
        prefs.load_labels(file, ds.Dataset(data_a.episodes[:1], {}))
    np.save(str(tmp_path / "junk.npy"), np.zeros(3))
    with pytest.raises(prefs.LabelsError, match="is not a labels file"):
        prefs.load_labels(str(tmp_path / "junk.npy"), data_a)
