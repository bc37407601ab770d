"""Encoded uploads (``upload_codec``): decode(encode(x)) within the codec's bound, stochastic rounding unbiased,
error feedback that delivers every innovation over many rounds (and its absence that does not), malformed payloads
refused, the ledger's bytes, and a bit-identical resume with the learners' residuals."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch as th
from stable_baselines3.common.env_util import make_vec_env

from sb3_lapg import LAPG, DistPG
from sb3_lapg.common.codecs import CODECS, LEVELS, CodecState, PayloadError, UploadCodec, rounding_noise

SIZES = (1, 2, 7, 64, 1001)  # odd sizes: int4's padding nibble


def _vectors(n: int) -> list[th.Tensor]:
    g = th.Generator().manual_seed(n)
    return [th.randn(n, generator=g), 1e-30 * th.randn(n, generator=g), 3e30 * th.randn(n, generator=g),
            th.zeros(n), th.linspace(-1, 1, n)]


@pytest.mark.parametrize("rounding", ["deterministic", "stochastic"])
@pytest.mark.parametrize("name", CODECS)
@pytest.mark.parametrize("n", SIZES)
def test_decode_of_encode_is_within_the_bound(name: str, rounding: str, n: int) -> None:
    codec = UploadCodec(name, rounding)
    expected_bytes = {"none": 4 * n, "fp16": 4 + 2 * n, "int8": 4 + n, "int4": 4 + math.ceil(n / 2)}[name]
    assert codec.nbytes(n) == expected_bytes
    for i, x in enumerate(_vectors(n)):
        noise = rounding_noise(0, i, n) if codec.needs_noise else None
        payload = codec.encode(x, noise)
        assert payload.dtype == th.uint8 and payload.numel() == expected_bytes
        decoded = codec.decode(payload, n)
        scale = float(x.abs().max())
        error = (decoded.double() - x.double()).abs().max().item()
        if name == "none":
            assert th.equal(decoded, x)
            continue
        # the bound, independently: half a level (deterministic), one level (stochastic), fp16's 2^-11 relative;
        # plus float32's own rounding of the scale and of q·s/L
        level = scale / LEVELS[name] if name in LEVELS else scale * 2.0**-10
        bound = (level / 2 if rounding == "deterministic" or name == "fp16" else level) + 4e-7 * scale
        assert error <= bound, (name, rounding, n, error, bound)
        assert decoded.abs().max() <= scale * (1 + 1e-6)


@pytest.mark.parametrize("name", ["int8", "int4"])
def test_stochastic_rounding_is_unbiased(name: str) -> None:
    """E decode(encode(x)) = x: the mean of 4000 independent encodings is within 5 standard errors of x (each
    entry's rounding error is at most one level, so its variance at most level²/4)."""
    codec, n, draws = UploadCodec(name, "stochastic"), 50, 4000
    x = th.linspace(-1, 1, n) * 0.7 + 0.05
    x[0] = 1.0  # sets the scale: s = 1
    mean = th.stack([codec.decode(codec.encode(x, rounding_noise(3, i, n)), n) for i in range(draws)]).double().mean(0)
    level = 1.0 / LEVELS[name]
    assert (mean - x.double()).abs().max() <= 5 * (level / 2) / math.sqrt(draws)
    # deterministic rounding is biased at the same points (what the error feedback then has to carry)
    det = UploadCodec(name, "deterministic")
    assert (det.decode(det.encode(x), n).double() - x.double()).abs().max() > 10 * (level / 2) / math.sqrt(draws)


def _rounds(codec: UploadCodec, feedback: bool, rounds: int, n: int = 40) -> tuple[th.Tensor, th.Tensor, th.Tensor]:
    """One learner uploading every round: its uploads u^j (a random walk), the controller's copy (the sum of the
    decoded innovations) and the learner's residual, computed here from the definitions."""
    g = th.Generator().manual_seed(1)
    state = CodecState(1, n)
    copy = th.zeros(1, n)
    u = th.zeros(1, n)
    for _ in range(rounds):
        u = u + 0.1 * th.randn(1, n, generator=g)
        _, _, sent = state.encode(codec, u - copy, np.array([0]), feedback)
        state.commit(np.array([True]), u - copy, sent)
        copy = copy + sent
    return u[0], copy[0], state.residual[0]


@pytest.mark.parametrize("rounding", ["deterministic", "stochastic"])
@pytest.mark.parametrize("name", ["int8", "int4"])
def test_error_feedback_delivers_every_innovation(name: str, rounding: str) -> None:
    """After 500 rounds the controller's copy differs from the learner's last upload by the last quantisation error
    only (at most one level of the last innovation's scale); without error feedback the errors add up."""
    codec = UploadCodec(name, rounding)
    u, copy, residual = _rounds(codec, True, 500)
    innovation_scale = 0.1 * 4.5  # |N(0, 0.1²)| < 0.45 for 40 entries, as the last innovation's scale bounds it
    assert (u - copy).abs().max() <= (codec.error_bound(innovation_scale + float(residual.abs().max())) + 1e-5)
    th.testing.assert_close(residual, (u - copy).double(), rtol=0, atol=1e-5)  # r_m = u_m^last − copy
    u_no, copy_no, residual_no = _rounds(codec, False, 500)
    assert (u_no - copy_no).abs().max() > 3 * (u - copy).abs().max()
    th.testing.assert_close(residual_no, (u_no - copy_no).double(), rtol=0, atol=1e-4)


def test_error_feedback_is_unbiased_over_many_rounds() -> None:
    """With stochastic rounding the controller's copy is an unbiased estimate of the learner's last upload: the mean
    of copy − u over 300 independent learners of 200 rounds is within 5 standard errors of 0."""
    codec, n, learners = UploadCodec("int4", "stochastic"), 8, 300
    g = th.Generator().manual_seed(2)
    state = CodecState(learners, n)
    copy = th.zeros(learners, n)
    u = th.zeros(learners, n)
    for _ in range(200):
        u = u + 0.1 * th.randn(learners, n, generator=g)
        _, _, sent = state.encode(codec, u - copy, np.arange(learners), True)
        state.commit(np.ones(learners, dtype=bool), u - copy, sent)
        copy = copy + sent
    gap = (copy - u).double()
    assert gap.abs().max() <= codec.error_bound(float((u - copy + gap.float()).abs().max()) + 1.0)
    assert abs(float(gap.mean())) <= 5 * float(gap.std()) / math.sqrt(gap.numel())


@pytest.mark.parametrize(("name", "corrupt", "message"), [
    ("int8", lambda b: b[:-1], "uint8 bytes"),
    ("int8", lambda b: th.cat([th.tensor([float("nan")]).view(th.uint8), b[4:]]), "scale"),
    ("int8", lambda b: th.cat([th.tensor([-1.0]).view(th.uint8), b[4:]]), "scale"),
    ("int8", lambda b: th.cat([b[:4], th.tensor([-128], dtype=th.int8).view(th.uint8), b[5:]]), "code outside"),
    ("int4", lambda b: th.cat([b[:4], th.tensor([0], dtype=th.uint8), b[5:]]), "code outside"),
    ("int4", lambda b: th.cat([b[:-1], th.tensor([0x08 | 0x30], dtype=th.uint8)]), "padding"),
    ("fp16", lambda b: th.cat([b[:4], th.tensor([float("inf")], dtype=th.float16).view(th.uint8), b[6:]]),
     "not finite"),
    ("fp16", lambda b: th.cat([b[:4], th.tensor([2.0], dtype=th.float16).view(th.uint8), b[6:]]), "outside"),
])
def test_malformed_payloads_are_refused(name: str, corrupt, message: str) -> None:
    codec = UploadCodec(name, "deterministic")
    payload = codec.encode(th.linspace(-1, 1, 7))
    assert codec.decode(payload, 7).shape == (7,)
    with pytest.raises(PayloadError, match=message):
        codec.decode(corrupt(payload), 7)


def test_bad_codec_options_name_the_argument() -> None:
    env = make_vec_env("CartPole-v1", n_envs=2, seed=0)
    with pytest.raises(ValueError, match="upload_codec='int2' is invalid"):
        LAPG("MlpPolicy", env, upload_codec="int2")
    with pytest.raises(ValueError, match="codec_rounding"):
        DistPG("MlpPolicy", env, upload_codec="int8", codec_rounding="up")
    with pytest.raises(ValueError, match="error_feedback"):
        LAPG("MlpPolicy", env, upload_codec="int8", error_feedback="yes")


def _model(cls=LAPG, **kwargs):
    env = make_vec_env("CartPole-v1", n_envs=3, seed=0)
    # a fixed n_steps per iteration (not whole episodes): the tests count iterations from the budget
    return cls("MlpPolicy", env, n_steps=200, n_episodes=None, seed=1, xi=0.5, **kwargs) if cls is LAPG else cls(
        "MlpPolicy", env, n_steps=200, n_episodes=None, seed=1, **kwargs)


@pytest.mark.parametrize("innovation", ["stale", "same_sample"])
def test_the_test_is_on_the_decoded_innovation_and_the_ledger_counts_its_bytes(innovation: str) -> None:
    model = _model(upload_codec="int8", innovation=innovation, upload="fresh").learn(200 * 3 * 5)
    ledger, p = model.communication, model.n_params
    assert ledger.bytes_per_upload == 4 + p
    assert ledger.bytes_uploaded == ledger.total_uploads * (4 + p)
    assert 3 * 1 <= ledger.total_uploads < 3 * 5
    # the lagged gradients are sums of decoded uploads: each row is a multiple of its uploads' levels, and the
    # residual is what it lacks of the learner's last upload, one level at most per entry of the last scale
    assert th.isfinite(model.rule.codec_state.residual).all()
    assert float(model.rule.codec_state.residual.abs().max()) > 0
    assert model.rule.codec_state.encoded.tolist() == [5.0] * 3
    distpg = _model(DistPG, upload_codec="int4").learn(200 * 3 * 2)
    assert distpg.communication.bytes_uploaded == 2 * 3 * (4 + (distpg.n_params + 1) // 2)
    assert _model().learn(200 * 3).communication.bytes_uploaded == 3 * 4 * p  # float32 by default


def test_stale_test_uses_what_is_sent() -> None:
    rule = _model(upload_codec="int4", innovation="stale", upload="fresh", codec_rounding="deterministic").rule
    g = th.Generator().manual_seed(0)
    fresh, lagged = th.randn(3, rule.codec_state.residual.shape[1], generator=g), th.zeros(3, 1)
    lagged = th.zeros_like(fresh)
    decision, sent = rule.learner_decision(fresh, None, lagged, 0.01, np.zeros(3), first_iteration=True)
    codec = UploadCodec("int4", "deterministic")
    for m in range(3):
        th.testing.assert_close(sent[m], codec.decode(decision.payload[m], fresh.shape[1]))
        assert decision.innovation_sq[m] == pytest.approx(float((sent[m].double() ** 2).sum()), rel=1e-6)
        assert decision.innovation_sq[m] != pytest.approx(float((fresh[m].double() ** 2).sum()), rel=1e-5)


@pytest.mark.parametrize("kwargs", [dict(upload_codec="int8"), dict(upload_codec="int4", error_feedback=False),
                                    dict(upload_codec="fp16", trigger="adaptive")])
def test_save_and_load_keep_the_residuals_bit_identical(tmp_path, kwargs) -> None:
    """A saved model's learners' residuals and rounding counts come back exactly; the loaded model then trains
    exactly as the one that was saved (the same env and torch seed for both)."""
    first = _model(**kwargs).learn(200 * 3 * 3)
    first.save(tmp_path / "m")
    loaded = LAPG.load(tmp_path / "m")
    assert th.equal(loaded.rule.codec_state.residual, first.rule.codec_state.residual)
    assert th.equal(loaded.rule.codec_state.encoded, first.rule.codec_state.encoded)
    assert float(first.rule.codec_state.residual.abs().max()) > 0
    for model in (first, loaded):
        model.set_env(make_vec_env("CartPole-v1", n_envs=3, seed=7))
        th.manual_seed(11)
        model.learn(200 * 3 * 3, reset_num_timesteps=False)
    assert th.equal(loaded.parameter_vector(), first.parameter_vector())
    assert th.equal(loaded.rule.codec_state.residual, first.rule.codec_state.residual)
    assert np.array_equal(loaded.communication.uploads, first.communication.uploads)
    assert loaded.communication.bytes_uploaded == first.communication.bytes_uploaded


def test_a_file_without_its_residuals_is_refused_and_the_codec_cannot_change_after_training(tmp_path) -> None:
    model = _model(upload_codec="int8").learn(200 * 3 * 2)
    with pytest.raises(ValueError, match="upload_codec='int4' cannot be set on a trained model"):
        model.upload_codec = "int4"
    model.codec_rounding = "deterministic"  # rounding may change: no state depends on it
    model.save(tmp_path / "m")
    import zipfile

    with zipfile.ZipFile(tmp_path / "m.zip") as src, zipfile.ZipFile(tmp_path / "bad.zip", "w") as dst:
        for item in src.infolist():
            data = src.read(item.filename)
            if item.filename == "pytorch_variables.pth":
                import io

                variables = th.load(io.BytesIO(data), weights_only=True)
                variables.pop("_codec_residual")
                buffer = io.BytesIO()
                th.save(variables, buffer)
                data = buffer.getvalue()
            dst.writestr(item, data)
    with pytest.raises(ValueError, match="lacks the learners' quantisation residuals"):
        LAPG.load(tmp_path / "bad.zip")
