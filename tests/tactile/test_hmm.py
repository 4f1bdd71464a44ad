"""Our Gaussian HMM against hmmlearn (the reference), analytic cases and bad data."""

import math
import warnings

import numpy as np
import pytest
from conftest import require

from stages.tactile.hmm import GaussianHMM, StreamingScorer
from stages.tactile.hmm_experiment import beta_rule, sectors

hmmlearn = require("hmmlearn.hmm")
K, D = 3, 5


def random_model(cov, rng, zeros=False):
    h = GaussianHMM(K, cov, standardize=False, cov_floor=0.0)
    h.offset, h.scale = np.zeros(D), np.ones(D)
    h.startprob = rng.dirichlet(np.ones(K))
    h.transmat = rng.dirichlet(np.ones(K), K)
    if zeros:  # a left-to-right model: exact zeros must stay -inf
        h.transmat = np.triu(h.transmat)
        h.transmat /= h.transmat.sum(axis=1, keepdims=True)
        h.startprob = np.array([1.0] + [0.0] * (K - 1))
    h.means = rng.normal(0, 2, (K, D))
    if cov == "full":
        a = rng.normal(size=(K, D, D))
        h.covars = a @ a.transpose(0, 2, 1) + 0.5 * np.eye(D)
    else:
        h.covars = rng.uniform(0.3, 2.0, (K, D))
    return h


def reference(h, n_iter=1):
    r = hmmlearn.GaussianHMM(K, covariance_type=h.covariance, init_params="", params="stmc",
                             n_iter=n_iter, covars_prior=0.0, covars_weight=0.0, min_covar=0.0,
                             means_weight=0.0, implementation="log", tol=-np.inf)
    r.startprob_, r.transmat_ = h.startprob.copy(), h.transmat.copy()
    r.means_, r.covars_ = h.means.copy(), h.covars.copy()
    return r


@pytest.mark.parametrize("cov", ["full", "diag"])
@pytest.mark.parametrize("zeros", [False, True])
def test_score_equals_hmmlearn(cov, zeros):
    rng = np.random.default_rng(1)
    h = random_model(cov, rng, zeros)
    seqs = [rng.normal(0, 2, (rng.integers(5, 40), D)) for _ in range(6)]
    r = reference(h)
    ours = h.score(seqs)
    ref = r.score(np.concatenate(seqs), [len(s) for s in seqs])
    assert ours == pytest.approx(ref, rel=1e-6)
    ll, post = h.score_samples(seqs[0])
    ref_ll, ref_post = r.score_samples(seqs[0])
    assert ll == pytest.approx(ref_ll, rel=1e-6)
    np.testing.assert_allclose(post, ref_post, atol=1e-8)


@pytest.mark.parametrize("cov", ["full", "diag"])
@pytest.mark.parametrize("zeros", [False, True])
def test_one_baum_welch_iteration_equals_hmmlearn(cov, zeros):
    rng = np.random.default_rng(2)
    h = random_model(cov, rng, zeros)
    seqs = [rng.normal(0, 2, (30, D)) for _ in range(8)]
    r = reference(h)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        r.fit(np.concatenate(seqs), [30] * 8)
    h.n_iter = 1
    h.fit(seqs, initialise=False)
    np.testing.assert_allclose(h.startprob, r.startprob_, rtol=1e-6, atol=1e-12)
    np.testing.assert_allclose(h.transmat, r.transmat_, rtol=1e-6, atol=1e-12)
    np.testing.assert_allclose(h.means, r.means_, rtol=1e-6, atol=1e-12)
    ref_cov = r.covars_ if cov == "full" else np.diagonal(r.covars_, axis1=1, axis2=2)
    np.testing.assert_allclose(h.covars, ref_cov, rtol=1e-6, atol=1e-12)


def test_scaled_recursions_equal_log_space_and_fall_back_on_underflow():
    """The E-step's scaled pass against the log-space one; and a frame that only a state the
    left-to-right model can no longer reach explains (its c_t underflows) goes the log way."""
    rng = np.random.default_rng(7)
    h = random_model("full", rng)
    logb = h.log_emissions(rng.normal(0, 2, (4, 30, D)))
    scaled, log = h._scaled_pass(logb), h._log_pass(logb)
    for a, b in zip(scaled, log, strict=True):
        np.testing.assert_allclose(a, b, rtol=1e-10, atol=1e-12)
    h = random_model("full", rng, zeros=True)
    h.transmat = np.triu(h.transmat, 1)
    h.transmat[-1, -1] = 1.0
    h.transmat /= h.transmat.sum(axis=1, keepdims=True)
    logb = rng.normal(size=(2, 6, K))
    logb[:, 5, -1] = -2000.0  # at step 5 the chain can only be in the last state
    assert h._scaled_pass(logb) is None
    gamma, xi, ll = h._log_pass(logb)
    assert np.isfinite(ll).all() and np.allclose(gamma.sum(axis=2), 1.0)


@pytest.mark.parametrize("cov", ["full", "diag"])
@pytest.mark.parametrize("zeros", [False, True])
@pytest.mark.parametrize("start", ["prior", "onset"])
def test_window_scores_equal_hmmlearn_on_each_window(cov, zeros, start):
    """hmmlearn scores each window as a sequence of its own from a given start distribution:
    pi for "onset"; for "prior", pi A^s, the model's state distribution s steps in (computed
    here by matrix powers, not by the code's recursion)."""
    rng = np.random.default_rng(8)
    h = random_model(cov, rng, zeros)
    x = rng.normal(0, 2, (3, 40, D))
    got = h.window_scores(x, 10, start)
    r = reference(h)
    for i in range(3):
        for t in (0, 4, 9, 10, 23, 39):
            s = max(0, t + 1 - 10)
            r.startprob_ = (h.startprob @ np.linalg.matrix_power(h.transmat, s)
                            if start == "prior" else h.startprob)
            assert got[i, t] == pytest.approx(r.score(x[i, s:t + 1]), rel=1e-9)


def test_a_window_from_the_prior_is_the_marginal_likelihood_of_its_frames():
    """Analytic: with identical emissions in every state the window's likelihood is the
    emissions' product whatever the start; with a chain that moves 0 -> 1 -> 2 and stays, and
    states that each explain one kind of frame, a window of state-2 frames late in the sequence
    is likely from the prior (the chain is in state 2 by then) and impossible from the onset."""
    h = GaussianHMM(3, "diag", standardize=False, cov_floor=0.0)
    h.offset, h.scale = np.zeros(1), np.ones(1)
    h.startprob = np.array([1.0, 0.0, 0.0])
    h.transmat = np.array([[0.0, 1.0, 0.0], [0.0, 0.0, 1.0], [0.0, 0.0, 1.0]])
    h.means = np.array([[0.0], [10.0], [20.0]])
    h.covars = np.ones((3, 1))
    x = np.array([[[0.0], [10.0], [20.0], [20.0], [20.0], [20.0]]])
    prior, onset = h.window_scores(x, 2, "prior")[0], h.window_scores(x, 2, "onset")[0]
    one = -0.5 * math.log(2 * math.pi)           # log N(mu | mu, 1)
    assert prior[5] == pytest.approx(2 * one)    # frames 4-5 from state 2, where the chain is
    assert onset[5] == -np.inf or onset[5] < 2 * one - 100
    np.testing.assert_allclose(h.state_priors(4), [[1, 0, 0], [0, 1, 0], [0, 0, 1], [0, 0, 1]])
    with pytest.raises(ValueError, match="window start 'middle'"):
        h.window_scores(x, 2, "middle")


def test_standardisation_keeps_likelihoods_in_data_units():
    rng = np.random.default_rng(3)
    seqs = [rng.normal(5, 30, (40, D)) for _ in range(10)]
    a = GaussianHMM(2, "full", n_iter=5, standardize=True, cov_floor=0.0, seed=0).fit(seqs)
    # the same model written out in data units scores the same
    b = GaussianHMM(2, "full", standardize=False, cov_floor=0.0)
    b.offset, b.scale = np.zeros(D), np.ones(D)
    b.startprob, b.transmat = a.startprob, a.transmat
    b.means = a.means * a.scale + a.offset
    b.covars = a.covars * np.outer(a.scale, a.scale)[None]
    assert a.score(seqs) == pytest.approx(b.score(seqs), rel=1e-9)


def test_sequences_from_two_known_hmms_are_classified():
    gens = []
    for shift in (0.0, 3.0):
        g = hmmlearn.GaussianHMM(2, covariance_type="diag", init_params="", params="")
        g.startprob_ = np.array([0.6, 0.4])
        g.transmat_ = np.array([[0.9, 0.1], [0.2, 0.8]])
        g.means_ = np.array([[shift] * D, [shift + 1.5] * D])
        g.covars_ = np.ones((2, D))
        gens.append(g)

    def draw(g, n, seed):
        return [g.sample(40, random_state=seed + i)[0] for i in range(n)]

    models = [GaussianHMM(2, cov, n_iter=30, seed=i).fit(draw(g, 30, 100 * i))
              for i, (g, cov) in enumerate(zip(gens, ["full", "diag"], strict=True))]
    correct = 0
    for truth, g in enumerate(gens):
        for s in draw(g, 20, 5000 + 100 * truth):
            correct += int(np.argmax([m.score(s) for m in models]) == truth)
    assert correct == 40
    assert np.all(np.diff(models[0].history) > -1e-9)  # EM never decreases the likelihood


def test_degenerate_data_trains_without_nan_and_nan_input_is_rejected():
    rng = np.random.default_rng(5)
    seqs = [np.column_stack([rng.normal(size=(50, D - 1)), np.full(50, 7.0)]) for _ in range(5)]
    seqs += [2 * seqs[0]]  # and two perfectly correlated sequences
    m = GaussianHMM(3, "full", n_iter=20, seed=1).fit(seqs)
    assert np.isfinite(m.score(seqs)) and np.isfinite(m.covars).all()
    assert np.all(np.linalg.eigvalsh(m.covars) > 0)
    bad = [s.copy() for s in seqs]
    bad[2][7, 3] = np.nan
    with pytest.raises(ValueError, match="sequence 2 contains NaN or infinity at step 7, "
                                         "feature 3"):
        GaussianHMM(2).fit(bad)
    with pytest.raises(ValueError, match="NaN"):
        m.score(bad[2])


@pytest.mark.parametrize("cov", ["full", "diag"])
@pytest.mark.parametrize("start", ["prior", "onset"])
def test_streaming_scorer_equals_batch_windows(cov, start):
    rng = np.random.default_rng(6)
    seqs = [rng.normal(size=(50, D)) for _ in range(6)]
    models = [GaussianHMM(3, cov, n_iter=5, seed=s).fit(seqs[s::2]) for s in range(2)]
    x = rng.normal(size=(1, 60, D))
    batch = np.stack([m.window_scores(x, 25, start)[0] for m in models])
    scorer = StreamingScorer(models, 25, start)
    stream = np.stack([scorer.update(v) for v in x[0]], axis=1)
    np.testing.assert_allclose(stream, batch, rtol=1e-10, atol=1e-8)
    if start == "onset":
        assert batch[0, 40] == pytest.approx(models[0].score(x[0, 16:41]), rel=1e-10)
    scorer.reset()   # a new sequence: the prior starts over at pi
    again = np.stack([scorer.update(v) for v in x[0]], axis=1)
    np.testing.assert_allclose(again, stream, rtol=1e-12)


def test_sectors_and_beta_rule():
    deg = np.array([0, 29.9, 30, 89, 90, 359.9])
    np.testing.assert_array_equal(sectors(np.radians(deg)), [0, 0, 1, 2, 3, 11])
    # model 0 leads by 10 per step from step 5 on; truth is 0 for trial 0, 1 for trial 1
    ll = np.zeros((2, 3, 20))
    ll[:, 0, 5:] = 10.0 * np.arange(1, 16)
    res = beta_rule(ll, np.array([0, 1]), [5.0, 100.0, 1000.0])
    assert res[0]["latency_s_median"] == pytest.approx(0.06)  # step 5 -> 60 ms
    assert res[0]["accuracy"] == pytest.approx(0.5) and res[0]["decided_fraction"] == 1.0
    assert res[1]["latency_s_median"] == pytest.approx(0.15)
    assert res[2]["decided_fraction"] == 0.0 and math.isnan(res[2]["accuracy"])


def test_beta_rule_on_trials_of_different_lengths():
    """Steps after a trial's end (NaN) never decide; a trial decides only before its end."""
    ll = np.full((2, 3, 30), np.nan)
    ll[:, :, :20] = 0.0
    ll[0, 1, :20] = 10.0 * np.arange(1, 21)      # trial 0: model 1 leads 10 per step
    ll[1, :, 20:] = 0.0
    ll[1, 2, :] = 10.0 * np.arange(1, 31)        # trial 1 lasts 30 steps: model 2 leads
    res = beta_rule(ll, np.array([1, 0]), [50.0, 250.0])
    assert res[0]["decided_fraction"] == 1.0 and res[0]["accuracy"] == pytest.approx(0.5)
    assert res[0]["correct_fraction"] == pytest.approx(0.5)
    assert res[0]["latency_s_median"] == pytest.approx(0.05)
    # 250 is reached at step 25: only by the trial that is still running then
    assert res[1]["decided_fraction"] == 0.5 and res[1]["accuracy"] == 0.0
    assert res[1]["latency_s_median"] == pytest.approx(0.25)


def test_window_logliks_respect_each_trials_length():
    from stages.tactile.hmm_experiment import window_logliks

    rng = np.random.default_rng(9)
    models = [random_model("diag", rng) for _ in range(2)]
    x = rng.normal(size=(3, 30, D))
    lengths = np.array([30, 12, 20])
    x[1, 12:] = np.nan
    x[2, 20:] = np.nan
    got = window_logliks(models, x, 10, lengths)
    assert np.isnan(got[1, :, 12:]).all() and np.isfinite(got[1, :, :12]).all()
    for i, n in enumerate(lengths):
        np.testing.assert_allclose(got[i, :, :n],
                                   window_logliks(models, x[i:i + 1, :n], 10)[0], rtol=1e-12)
