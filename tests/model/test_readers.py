"""The reading-only readers: n-gram probabilities by hand, the HMM's forward algorithm against
enumerating every path of hidden states, Baum-Welch raising the likelihood."""

from __future__ import annotations

import itertools

import numpy as np
import pytest

from sct_model.readers import HMMReader, NGramReader, ObjectReaders


def test_an_ngram_shrinks_from_the_uniform_through_each_shorter_context() -> None:
    # the sequence 0 1 0 1 1 over 2 readings, order 2, prior m = 2
    reader = NGramReader(2, 2, prior=2.0)
    seq = [0, 1, 0, 1, 1]
    for t, s in enumerate(seq):
        reader.count(seq[:t], s)
    # order 0: N(0) = 2, N(1) = 3 of 5: q0(1) = (3 + 2/2) / (5 + 2) = 4/7
    q0 = np.array([(2 + 1) / 7, (3 + 1) / 7])
    assert reader.predict([]) == pytest.approx(q0)
    # order 1 after a 1: the readings after a 1 are 0 (t=2) and 1 (t=4): N = (1, 1), 2 in all
    q1 = (np.array([1.0, 1.0]) + 2 * q0) / (2 + 2)
    assert reader.predict([1]) == pytest.approx(q1)
    # order 2 after 0 1: once followed by 0 (t=2), once by 1 (t=4)
    q2 = (np.array([1.0, 1.0]) + 2 * q1) / (2 + 2)
    assert reader.predict([0, 1]) == pytest.approx(q2)
    assert reader.predict([1, 1, 0, 1]) == pytest.approx(q2)  # only the last 2 matter
    # a context never seen falls back on the shorter one: after 1 1, nothing was read
    assert reader.predict([1, 1]) == pytest.approx(q1)
    assert float(np.sum(reader.predict([0, 0]))) == pytest.approx(1.0)


def test_an_ngram_refuses_a_bad_setting() -> None:
    with pytest.raises(ValueError, match="allowed"):
        NGramReader(5, 1, prior=0.0)


def _tiny() -> HMMReader:
    return HMMReader(
        np.array([0.6, 0.4]),
        np.array([[0.7, 0.3], [0.2, 0.8]]),
        np.array([[0.9, 0.1], [0.3, 0.7]]),
    )


def test_the_forward_likelihood_is_the_sum_over_every_path_of_hidden_states() -> None:
    hmm = _tiny()
    for readings in ([0], [1, 0], [0, 1, 1, 0], [1, 1, 1, 0, 1]):
        total = 0.0
        for path in itertools.product(range(2), repeat=len(readings)):
            p = hmm.initial[path[0]] * hmm.emission[path[0], readings[0]]
            for t in range(1, len(readings)):
                p *= hmm.transition[path[t - 1], path[t]] * hmm.emission[path[t], readings[t]]
            total += p
        assert hmm.log_likelihood(readings) == pytest.approx(np.log(total), abs=1e-12)


def test_the_filter_predicts_each_reading_as_the_likelihood_ratio_of_prefixes() -> None:
    hmm, readings = _tiny(), [0, 1, 1, 0]
    belief = hmm.start()
    for t, s in enumerate(readings):
        ratio = np.exp(hmm.log_likelihood(readings[: t + 1]) - hmm.log_likelihood(readings[:t]))
        assert float(hmm.predict(belief)[s]) == pytest.approx(ratio)
        belief = hmm.update(belief, s)


def test_baum_welch_raises_the_likelihood_and_recovers_a_sticky_chain() -> None:
    rng = np.random.default_rng(3)
    truth = _tiny()
    seqs = []
    for _ in range(40):  # 40 sequences of 50 readings drawn from the tiny model
        z, seq = int(rng.choice(2, p=truth.initial)), []
        for _ in range(50):
            seq.append(int(rng.choice(2, p=truth.emission[z])))
            z = int(rng.choice(2, p=truth.transition[z]))
        seqs.append(seq)
    seqs.append([1, 0, 1])  # a shorter one runs in a batch of its own
    model, history = HMMReader.fit(seqs, 2, 2, np.random.default_rng(0), iterations=300, tol=0)
    assert all(b >= a - 1e-6 for a, b in itertools.pairwise(history))
    assert history[-1] > history[0]
    fitted = sum(model.log_likelihood(q) for q in seqs)
    assert fitted >= history[-1] - 1e-6  # the last model is at least as good as its parent
    assert fitted > sum(truth.log_likelihood(q) for q in seqs) - 10  # about as good as truth


def test_an_hmm_refuses_rows_that_are_not_probabilities() -> None:
    with pytest.raises(ValueError, match="sum"):
        HMMReader(np.array([0.5, 0.6]), np.eye(2), np.eye(2))
    with pytest.raises(ValueError, match="agree"):
        HMMReader(np.array([1.0]), np.eye(2), np.eye(2))
    with pytest.raises(ValueError, match="readings"):
        HMMReader.fit([[0, 3]], 2, 2, np.random.default_rng(0))


def test_object_readers_learn_per_object_and_give_zero_to_an_object_never_met() -> None:
    readers = ObjectReaders(2, orders=(1,), hmm_states=2, iterations=5)
    for s in [0, 0, 0, 0, 0, 0]:
        readers.learn("still", s)
    for s in [0, 1, 0, 1, 0, 1]:
        readers.learn("flip", s)
    readers.fit(np.random.default_rng(0))
    assert readers.names == ("ngram1", "hmm")
    assert len(readers.sequences["still"]) == len(readers.sequences["flip"]) == 1
    readers.start(0)
    ev = readers.evidence(0, ("still", "flip", "other"))
    assert ev["ngram1"]["still"] > ev["ngram1"]["flip"] and ev["ngram1"]["other"] == 0.0
    assert ev["hmm"]["other"] == 0.0 and 0 < ev["hmm"]["flip"] < 1
    ev = readers.evidence(1, ("still", "flip"))  # after a 0 the flipping object reads 1
    assert ev["ngram1"]["flip"] > ev["ngram1"]["still"]
