"""A BERT encoder with mean pooling, written out as an ONNX graph for one unpadded text.

This is what the library's single-query path runs in ONNX Runtime (see `_embed.py`). The
graph is built here from the model's own weights rather than exported from torch: for one
text of n tokens the linear layers work on 2-D (n x hidden) tensors, so each is one fused
Gemm (bias included) and query/key/value are one Gemm; the only reshapes are constant ones
around attention, not the shape arithmetic of a general batched export, which the torch
exporters produce by the hundred per query (and the TorchScript one is deprecated, the
torch.export one takes ~6 s and its graph runs slower). No attention mask is needed: one
text has no padding.

Only the plain BERT layout is built (absolute positions, exact-erf GELU, post-LayerNorm);
for anything else `bert_mean_pool_graph` raises `UnsupportedModel` and the caller keeps torch.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from typing import Any

import numpy as np
import numpy.typing as npt

__all__ = ["INPUTS", "UnsupportedModel", "bert_mean_pool_graph"]

# Graph inputs, both int64 of shape (1, n): what a tokenizer returns for one text.
INPUTS = ("input_ids", "token_type_ids")
_OPSET = 17  # LayerNormalization is a standard op from 17 on


class UnsupportedModel(ValueError):
    """The encoder is not the plain BERT layout that this graph reproduces."""


def bert_mean_pool_graph(config: Any, weights: Mapping[str, npt.NDArray[np.float32]]) -> bytes:
    """Serialised ONNX model: (input_ids, token_type_ids) -> mean of the last hidden states.

    Args:
        config: the Hugging Face `BertConfig` of the encoder.
        weights: its `state_dict()` as float32 numpy arrays (names as in `BertModel`).

    Raises:
        UnsupportedModel: another architecture, activation or position scheme.
    """
    import onnx
    from onnx import TensorProto, helper, numpy_helper

    layout = (
        getattr(config, "model_type", None),
        getattr(config, "hidden_act", None),
        getattr(config, "position_embedding_type", "absolute"),
    )
    if layout != ("bert", "gelu", "absolute"):
        raise UnsupportedModel(f"(model_type, hidden_act, positions) = {layout}")
    hidden, heads = int(config.hidden_size), int(config.num_attention_heads)
    head_dim, eps = hidden // heads, float(config.layer_norm_eps)

    nodes: list[Any] = []
    inits: list[Any] = []

    def init(name: str, value: npt.ArrayLike, dtype: Any = np.float32) -> str:
        inits.append(numpy_helper.from_array(np.ascontiguousarray(value, dtype=dtype), name))
        return name

    def w(key: str) -> npt.NDArray[np.float32]:
        try:
            return weights[key]
        except KeyError as exc:
            raise UnsupportedModel(f"no weight {key!r}") from exc

    def op(kind: str, inputs: list[str], out: str, **attrs: Any) -> str:
        nodes.append(helper.make_node(kind, inputs, [out], **attrs))
        return out

    def layer_norm(x: str, prefix: str, out: str) -> str:
        g = init(f"{prefix}.weight", w(f"{prefix}.weight"))
        b = init(f"{prefix}.bias", w(f"{prefix}.bias"))
        return op("LayerNormalization", [x, g, b], out, axis=-1, epsilon=eps)

    def linear(x: str, prefix: str, out: str) -> str:
        # torch keeps Linear weights as (out, in): Gemm reads them transposed in place.
        wt = init(f"{prefix}.weight", w(f"{prefix}.weight"))
        b = init(f"{prefix}.bias", w(f"{prefix}.bias"))
        return op("Gemm", [x, wt, b], out, transB=1)

    # Embeddings: word + token type + position 0..n-1, then LayerNorm.
    init("axis0", [0], np.int64)
    ids = op("Squeeze", ["input_ids", "axis0"], "ids")
    types = op("Squeeze", ["token_type_ids", "axis0"], "types")
    n = op("Shape", ["input_ids"], "n", start=1, end=2)
    pos_table = init("pos_table", w("embeddings.position_embeddings.weight"))
    words = init("word_table", w("embeddings.word_embeddings.weight"))
    type_table = init("type_table", w("embeddings.token_type_embeddings.weight"))
    e_word = op("Gather", [words, ids], "e_word")
    e = op("Add", [e_word, op("Gather", [type_table, types], "e_type")], "e_wt")
    e = op("Add", [e, op("Slice", [pos_table, "axis0", n, "axis0"], "e_pos")], "e_sum")
    x = layer_norm(e, "embeddings.LayerNorm", "x0")

    init("qkv_shape", [-1, 3, heads, head_dim], np.int64)  # (n, q|k|v, head, head_dim)
    init("flat_shape", [-1, hidden], np.int64)
    init("scale", [1.0 / math.sqrt(head_dim)])
    init("half", [0.5])
    init("one", [1.0])
    init("inv_sqrt2", [1.0 / math.sqrt(2.0)])
    for i in range(int(config.num_hidden_layers)):
        p, a = f"encoder.layer.{i}", f"encoder.layer.{i}.attention"
        qkv_w = np.concatenate([w(f"{a}.self.{k}.weight") for k in ("query", "key", "value")])
        qkv_b = np.concatenate([w(f"{a}.self.{k}.bias") for k in ("query", "key", "value")])
        qkv = op("Gemm", [x, init(f"{p}.qkv.weight", qkv_w), init(f"{p}.qkv.bias", qkv_b)],
                 f"{p}.qkv", transB=1)  # fmt: skip
        qkv = op("Reshape", [qkv, "qkv_shape"], f"{p}.qkv4")
        qkv = op("Transpose", [qkv], f"{p}.qkvT", perm=[1, 2, 0, 3])  # (3, head, n, head_dim)
        q, k, v = f"{p}.q", f"{p}.k", f"{p}.v"
        nodes.append(helper.make_node("Split", [qkv], [q, k, v], axis=0))  # equal thirds
        kt = op("Transpose", [k], f"{p}.kT", perm=[0, 1, 3, 2])
        scores = op("Mul", [op("MatMul", [q, kt], f"{p}.qk"), "scale"], f"{p}.scores")
        probs = op("Softmax", [scores], f"{p}.probs", axis=-1)
        ctx = op("MatMul", [probs, v], f"{p}.ctx")
        ctx = op("Transpose", [ctx], f"{p}.ctxT", perm=[0, 2, 1, 3])  # (1, n, head, head_dim)
        ctx = op("Reshape", [ctx, "flat_shape"], f"{p}.ctx2")
        att = linear(ctx, f"{a}.output.dense", f"{p}.att")
        x = layer_norm(op("Add", [att, x], f"{p}.res1"), f"{a}.output.LayerNorm", f"{p}.x1")
        h = linear(x, f"{p}.intermediate.dense", f"{p}.h")
        # GELU(h) = h/2 (1 + erf(h / sqrt 2)); ONNX Runtime fuses this pattern into one op.
        erf = op("Erf", [op("Mul", [h, "inv_sqrt2"], f"{p}.hs")], f"{p}.erf")
        gelu = op("Mul", [op("Mul", [h, "half"], f"{p}.hh"), op("Add", [erf, "one"], f"{p}.e1")],
                  f"{p}.gelu")  # fmt: skip
        out = linear(gelu, f"{p}.output.dense", f"{p}.out")
        x = layer_norm(op("Add", [out, x], f"{p}.res2"), f"{p}.output.LayerNorm", f"{p}.x2")
    op("ReduceMean", [x], "pooled", axes=[0], keepdims=1)

    tokens = ["batch", "tokens"]
    graph = helper.make_graph(
        nodes,
        "bert_mean_pool",
        [helper.make_tensor_value_info(name, TensorProto.INT64, tokens) for name in INPUTS],
        [helper.make_tensor_value_info("pooled", TensorProto.FLOAT, [1, hidden])],
        inits,
    )
    model = helper.make_model(graph, opset_imports=[helper.make_opsetid("", _OPSET)])
    model.ir_version = 8  # readable by every ONNX Runtime that supports opset 17
    onnx.checker.check_model(model)
    return bytes(model.SerializeToString())
