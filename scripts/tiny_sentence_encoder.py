#!/usr/bin/env python3
"""A tiny sentence encoder in all-MiniLM-L6-v2's file layout, for tests of m2dm's frozen text conditioning
(`m2dm train diffusion --text-encoder minilm:PATH`; tests/diffusion_cli.rs and crates/m2dm-diffusion/tests).

Writes tests/fixtures/text/minilm_tiny/:

- tokenizer.json: a BERT WordPiece tokeniser (lower-casing, BERT's pre-tokeniser, `[CLS] ... [SEP]`) whose
  vocabulary is the 5 special tokens, the 26 letters as `##` pieces and whole words, and every word of
  tests/fixtures/text/captions_synthetic.txt and captions_handwritten.txt (so the synthetic captions tokenise
  to whole words, and other words to letters);
- config.json + model.safetensors: a randomly initialised BertModel over that vocabulary (width 16, 1 layer,
  2 heads, MLP 32, 64 positions), weights N(0, 0.3) and layer norms at identity, so that
  captions get distinct features;
- sentence_bert_config.json (max_seq_length 64) and modules.json (Transformer, mean Pooling, Normalize) with
  1_Pooling/config.json, as sentence-transformers writes them.

Run from the repository root with the packages of scripts/requirements-text.txt:

    /tmp/venv-text/bin/python scripts/tiny_sentence_encoder.py

Deterministic for given package versions (seed 0).
"""

import json
import pathlib
import re

import torch
from tokenizers import Tokenizer, decoders, models, normalizers, pre_tokenizers, processors
from transformers import BertConfig, BertModel

ROOT = pathlib.Path(__file__).resolve().parent.parent
TEXT = ROOT / "tests" / "fixtures" / "text"
OUT = TEXT / "minilm_tiny"
SPECIAL = ["[PAD]", "[UNK]", "[CLS]", "[SEP]", "[MASK]"]


def words() -> list[str]:
    found = set()
    for name in ["captions_synthetic.txt", "captions_handwritten.txt"]:
        for line in (TEXT / name).read_text().splitlines():
            found.update(re.findall(r"[a-z]+", line.lower()))
    return sorted(found)


def main() -> None:
    OUT.mkdir(parents=True, exist_ok=True)
    letters = [chr(c) for c in range(ord("a"), ord("z") + 1)]
    vocab_list = SPECIAL + [f"##{c}" for c in letters]
    vocab_list += [w for w in letters + words() if w not in vocab_list]
    vocab = {token: i for i, token in enumerate(dict.fromkeys(vocab_list))}
    tokenizer = Tokenizer(models.WordPiece(vocab, unk_token="[UNK]", max_input_chars_per_word=100))
    tokenizer.normalizer = normalizers.BertNormalizer(lowercase=True)
    tokenizer.pre_tokenizer = pre_tokenizers.BertPreTokenizer()
    tokenizer.post_processor = processors.TemplateProcessing(
        single="[CLS] $A [SEP]",
        pair="[CLS] $A [SEP] $B:1 [SEP]:1",
        special_tokens=[("[CLS]", vocab["[CLS]"]), ("[SEP]", vocab["[SEP]"])],
    )
    tokenizer.decoder = decoders.WordPiece()
    tokenizer.save(str(OUT / "tokenizer.json"))

    torch.manual_seed(0)
    config = BertConfig(
        vocab_size=len(vocab),
        hidden_size=16,
        num_hidden_layers=1,
        num_attention_heads=2,
        intermediate_size=32,
        max_position_embeddings=64,
        hidden_dropout_prob=0.0,
        attention_probs_dropout_prob=0.0,
    )
    model = BertModel(config, add_pooling_layer=False).eval()
    with torch.no_grad():
        for name, p in model.named_parameters():
            if "LayerNorm" in name:
                # Layer norms at identity: with random gains and biases the features are nearly constant.
                p.fill_(1.0 if name.endswith("weight") else 0.0)
            else:
                p.normal_(0.0, 0.3)
    model.save_pretrained(OUT, safe_serialization=True)

    (OUT / "sentence_bert_config.json").write_text(json.dumps({"max_seq_length": 64, "do_lower_case": False}))
    modules = [
        {"idx": 0, "name": "0", "path": "", "type": "sentence_transformers.models.Transformer"},
        {"idx": 1, "name": "1", "path": "1_Pooling", "type": "sentence_transformers.models.Pooling"},
        {"idx": 2, "name": "2", "path": "2_Normalize", "type": "sentence_transformers.models.Normalize"},
    ]
    (OUT / "modules.json").write_text(json.dumps(modules, indent=2))
    (OUT / "1_Pooling").mkdir(exist_ok=True)
    pooling = {
        "word_embedding_dimension": 16,
        "pooling_mode_cls_token": False,
        "pooling_mode_mean_tokens": True,
        "pooling_mode_max_tokens": False,
        "pooling_mode_mean_sqrt_len_tokens": False,
    }
    (OUT / "1_Pooling" / "config.json").write_text(json.dumps(pooling, indent=2))
    print(f"wrote {OUT}: {len(vocab)} tokens")


if __name__ == "__main__":
    main()
