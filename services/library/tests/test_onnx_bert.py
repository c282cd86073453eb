"""The hand-built ONNX BERT graph against torch's BERT, on small random models."""

from __future__ import annotations

import re

import numpy as np
import onnxruntime
import pytest
import torch
from transformers import BertConfig, BertModel
from triplebus.services.library._onnx_bert import INPUTS, UnsupportedModel, bert_mean_pool_graph


def _model(**overrides: object) -> BertModel:
    torch.manual_seed(0)
    cfg = BertConfig(
        vocab_size=97, hidden_size=48, num_hidden_layers=3, num_attention_heads=6,
        intermediate_size=96, max_position_embeddings=64, type_vocab_size=2, **overrides,
    )  # fmt: skip
    return BertModel(cfg, add_pooling_layer=False).eval()


def _weights(model: BertModel) -> dict[str, np.ndarray]:
    return {k: v.detach().numpy() for k, v in model.state_dict().items()}


@pytest.mark.parametrize("n_tokens", [1, 2, 7, 64])
def test_graph_matches_torch_mean_of_last_hidden_state(n_tokens: int) -> None:
    model = _model()
    session = onnxruntime.InferenceSession(
        bert_mean_pool_graph(model.config, _weights(model)), providers=["CPUExecutionProvider"]
    )
    rng = np.random.default_rng(n_tokens)
    ids = rng.integers(0, 97, size=(1, n_tokens), dtype=np.int64)
    types = rng.integers(0, 2, size=(1, n_tokens), dtype=np.int64)  # both type rows used
    (got,) = session.run(None, {INPUTS[0]: ids, INPUTS[1]: types})
    with torch.inference_mode():
        hidden = model(
            input_ids=torch.from_numpy(ids), token_type_ids=torch.from_numpy(types)
        ).last_hidden_state
    want = hidden.mean(1).numpy()
    assert got.shape == (1, 48)
    np.testing.assert_allclose(got, want, atol=2e-6, rtol=1e-5)


@pytest.mark.parametrize(
    ("overrides", "named"),
    [({"hidden_act": "relu"}, "relu"), ({"position_embedding_type": "relative_key"}, "relative")],
)
def test_other_layouts_are_refused_not_approximated(
    overrides: dict[str, object], named: str
) -> None:
    model = _model(**overrides)
    with pytest.raises(UnsupportedModel, match=named):
        bert_mean_pool_graph(model.config, _weights(model))


def test_missing_weight_is_named() -> None:
    model = _model()
    weights = _weights(model)
    del weights["encoder.layer.2.output.dense.bias"]
    with pytest.raises(UnsupportedModel, match=re.escape("encoder.layer.2.output.dense.bias")):
        bert_mean_pool_graph(model.config, weights)
