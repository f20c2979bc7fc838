#!/usr/bin/env python3
"""A small published-format evaluator and its reference embeddings, for m2dm's evaluator import
(crates/m2dm-eval/src/evaluator/import.rs; test crates/m2dm-eval/tests/evaluator_import.rs).

Builds Guo et al.'s text-motion matching networks exactly as their `text-to-motion` code defines them
(`networks/modules.py`: MovementConvEncoder, TextEncoderBiGRUCo, MotionEncoderBiGRUCo) at tiny sizes, with
seeded random weights (biases and initial states included), and writes them as the release writes
`text_mot_match/model/finest.tar`: `torch.save` of a dict with the three state dicts, the two Adam optimiser
states and the epoch/iteration counters. The GloVe files (`our_vab_data.npy`, `our_vab_words.pkl`,
`our_vab_idx.pkl`) hold a few words with random vectors, and `meta/mean.npy`, `meta/std.npy` the motion
statistics, as in the release's layout.

The reference embeddings come from Guo et al.'s `EvaluatorModelWrapper.get_co_embeddings` path: captions
through `WordVectorizer` (sos/eos framing, unk padding to max_text_len + 2, VIP classes), motions normalised,
cut to a multiple of 4 frames, zero-padded, sorted by length, `motions[..., :-4]` into the movement encoder,
`m_lens // 4` into the motion encoder, `pack_padded_sequence` in both GRUs.

Run from the repository root (torch and numpy; see scripts/requirements-evaluator.txt):

    python3 -m pip install -r scripts/requirements-evaluator.txt
    python3 scripts/evaluator_reference.py          # rewrites tests/fixtures/evaluator/

Deterministic for given torch/numpy versions. It also writes the same checkpoint in PyTorch's legacy
(non-zip) format as `legacy/finest.tar`, which the import must read too.
"""

import json
import os
import pickle

import numpy as np
import torch
import torch.nn as nn
from torch.nn.utils.rnn import pack_padded_sequence

OUT = os.path.join(os.path.dirname(os.path.abspath(__file__)), "..", "tests", "fixtures", "evaluator")

# --- Guo et al.'s modules (networks/modules.py), verbatim up to formatting ------------------------------


def init_weight(m):
    if isinstance(m, (nn.Conv1d, nn.Linear, nn.ConvTranspose1d)):
        nn.init.xavier_normal_(m.weight)
        if m.bias is not None:
            nn.init.constant_(m.bias, 0)


class MovementConvEncoder(nn.Module):
    def __init__(self, input_size, hidden_size, output_size):
        super().__init__()
        self.main = nn.Sequential(
            nn.Conv1d(input_size, hidden_size, 4, 2, 1),
            nn.Dropout(0.2, inplace=True),
            nn.LeakyReLU(0.2, inplace=True),
            nn.Conv1d(hidden_size, output_size, 4, 2, 1),
            nn.Dropout(0.2, inplace=True),
            nn.LeakyReLU(0.2, inplace=True),
        )
        self.out_net = nn.Linear(output_size, output_size)
        self.main.apply(init_weight)
        self.out_net.apply(init_weight)

    def forward(self, inputs):
        inputs = inputs.permute(0, 2, 1)
        outputs = self.main(inputs).permute(0, 2, 1)
        return self.out_net(outputs)


class TextEncoderBiGRUCo(nn.Module):
    def __init__(self, word_size, pos_size, hidden_size, output_size):
        super().__init__()
        self.pos_emb = nn.Linear(pos_size, word_size)
        self.input_emb = nn.Linear(word_size, hidden_size)
        self.gru = nn.GRU(hidden_size, hidden_size, batch_first=True, bidirectional=True)
        self.output_net = nn.Sequential(
            nn.Linear(hidden_size * 2, hidden_size),
            nn.LayerNorm(hidden_size),
            nn.LeakyReLU(0.2, inplace=True),
            nn.Linear(hidden_size, output_size),
        )
        self.input_emb.apply(init_weight)
        self.pos_emb.apply(init_weight)
        self.output_net.apply(init_weight)
        self.hidden_size = hidden_size
        self.hidden = nn.Parameter(torch.randn((2, 1, self.hidden_size), requires_grad=True))

    def forward(self, word_embs, pos_onehot, cap_lens):
        num_samples = word_embs.shape[0]
        pos_embs = self.pos_emb(pos_onehot)
        inputs = word_embs + pos_embs
        input_embs = self.input_emb(inputs)
        hidden = self.hidden.repeat(1, num_samples, 1)
        cap_lens = cap_lens.data.tolist()
        emb = pack_padded_sequence(input_embs, cap_lens, batch_first=True)
        gru_seq, gru_last = self.gru(emb, hidden)
        gru_last = torch.cat([gru_last[0], gru_last[1]], dim=-1)
        return self.output_net(gru_last)


class MotionEncoderBiGRUCo(nn.Module):
    def __init__(self, input_size, hidden_size, output_size):
        super().__init__()
        self.input_emb = nn.Linear(input_size, hidden_size)
        self.gru = nn.GRU(hidden_size, hidden_size, batch_first=True, bidirectional=True)
        self.output_net = nn.Sequential(
            nn.Linear(hidden_size * 2, hidden_size),
            nn.LayerNorm(hidden_size),
            nn.LeakyReLU(0.2, inplace=True),
            nn.Linear(hidden_size, output_size),
        )
        self.input_emb.apply(init_weight)
        self.output_net.apply(init_weight)
        self.hidden_size = hidden_size
        self.hidden = nn.Parameter(torch.randn((2, 1, self.hidden_size), requires_grad=True))

    def forward(self, inputs, m_lens):
        num_samples = inputs.shape[0]
        input_embs = self.input_emb(inputs)
        hidden = self.hidden.repeat(1, num_samples, 1)
        cap_lens = m_lens.data.tolist()
        emb = pack_padded_sequence(input_embs, cap_lens, batch_first=True)
        gru_seq, gru_last = self.gru(emb, hidden)
        gru_last = torch.cat([gru_last[0], gru_last[1]], dim=-1)
        return self.output_net(gru_last)


# --- Guo et al.'s WordVectorizer (utils/word_vectorizer.py) ----------------------------------------------

POS_enumerator = {
    "VERB": 0, "NOUN": 1, "DET": 2, "ADP": 3, "NUM": 4, "AUX": 5, "PRON": 6, "ADJ": 7, "ADV": 8,
    "Loc_VIP": 9, "Body_VIP": 10, "Obj_VIP": 11, "Act_VIP": 12, "Desc_VIP": 13, "OTHER": 14,
}
Loc_list = ("left", "right", "clockwise", "counterclockwise", "anticlockwise", "forward", "back", "backward",
            "up", "down", "straight", "curve")
Body_list = ("arm", "chin", "foot", "feet", "face", "hand", "mouth", "leg", "waist", "eye", "knee", "shoulder",
             "thigh")
Obj_List = ("stair", "dumbbell", "chair", "window", "floor", "car", "ball", "handrail", "baseball", "basketball")
Act_list = ("walk", "run", "swing", "pick", "bring", "kick", "put", "squat", "throw", "hop", "dance", "jump",
            "turn", "stumble", "dance", "stop", "sit", "lift", "lower", "raise", "wash", "stand", "kneel", "stroll",
            "rub", "bend", "balance", "flap", "jog", "shuffle", "lean", "rotate", "spin", "spread", "climb")
Desc_list = ("slowly", "carefully", "fast", "careful", "slow", "quickly", "happy", "angry", "sad", "happily",
             "angrily", "sadly")
VIP_dict = {"Loc_VIP": Loc_list, "Body_VIP": Body_list, "Obj_VIP": Obj_List, "Act_VIP": Act_list,
            "Desc_VIP": Desc_list}


class WordVectorizer:
    def __init__(self, vectors, words, word2idx):
        self.word2vec = {w: vectors[word2idx[w]] for w in words}

    def _get_pos_ohot(self, pos):
        pos_vec = np.zeros(len(POS_enumerator))
        if pos in POS_enumerator:
            pos_vec[POS_enumerator[pos]] = 1
        else:
            pos_vec[POS_enumerator["OTHER"]] = 1
        return pos_vec

    def __getitem__(self, item):
        word, pos = item.split("/")
        if word in self.word2vec:
            word_vec = self.word2vec[word]
            vip_pos = None
            for key, values in VIP_dict.items():
                if word in values:
                    vip_pos = key
                    break
            if vip_pos is not None:
                pos_vec = self._get_pos_ohot(vip_pos)
            else:
                pos_vec = self._get_pos_ohot(pos)
        else:
            word_vec = self.word2vec["unk"]
            pos_vec = self._get_pos_ohot("OTHER")
        return word_vec, pos_vec


# --- the fixture -----------------------------------------------------------------------------------------

DIM_POSE, DIM_WORD, TEXT_H, COEMB, MOTION_H, MOV_H, MOV_LATENT = 263, 6, 8, 8, 10, 8, 7
MAX_TEXT_LEN, UNIT = 20, 4
WORDS = ["sos", "eos", "unk", "a", "person", "walk", "forward", "left", "hand", "slowly", "jump", "the", "man"]
CAPTIONS = [
    "a person walks forward.#a/DET person/NOUN walk/VERB forward/ADV#0.0#0.0",
    "the man waves his left hand slowly.#the/DET man/NOUN wave/VERB his/PRON left/ADJ hand/NOUN slowly/ADV#0.0#0.0",
    "jump.#jump/VERB#0.0#0.0",
    # 23 tokens: cropped to 20.
    "x#" + " ".join(["a/DET", "person/NOUN", "jump/VERB", "forward/ADV", "the/DET", "left/ADJ"] * 3
                    + ["hand/NOUN", "dance/VERB", "man/NOUN", "slowly/ADV", "unknownword/NOUN"]) + "#0.0#0.0",
    "a man dances.#a/DET man/NOUN dance/VERB#0.0#0.0",
]
MOTION_FRAMES = [40, 23, 64, 8, 37]


def main():
    torch.manual_seed(0)
    rng = np.random.default_rng(0)
    mov = MovementConvEncoder(DIM_POSE - 4, MOV_H, MOV_LATENT)
    text = TextEncoderBiGRUCo(DIM_WORD, len(POS_enumerator), TEXT_H, COEMB)
    motion = MotionEncoderBiGRUCo(MOV_LATENT, MOTION_H, COEMB)
    # Non-zero biases everywhere, so that a bias mapped to the wrong place shows.
    with torch.no_grad():
        for m in (mov, text, motion):
            for name, p in m.named_parameters():
                if name.endswith("bias") or name.startswith("output_net.1"):
                    p.add_(torch.randn_like(p) * 0.3)
    opt_text = torch.optim.Adam(text.parameters(), lr=1e-4)
    opt_motion = torch.optim.Adam(list(motion.parameters()) + list(mov.parameters()), lr=1e-4)
    # One optimiser step, so that the optimiser states hold tensors under integer keys, as in the release.
    dummy_text = text(torch.zeros(2, 3, DIM_WORD), torch.zeros(2, 3, len(POS_enumerator)), torch.tensor([3, 2]))
    dummy_motion = motion(mov(torch.zeros(2, 8, DIM_POSE - 4)), torch.tensor([2, 1]))
    (dummy_text.square().mean() + dummy_motion.square().mean()).backward()
    opt_text.step()
    opt_motion.step()
    state = {
        "movement_encoder": mov.state_dict(),
        "text_encoder": text.state_dict(),
        "motion_encoder": motion.state_dict(),
        "opt_text_encoder": opt_text.state_dict(),
        "opt_motion_encoder": opt_motion.state_dict(),
        "epoch": 12,
        "iter": 3456,
    }
    os.makedirs(os.path.join(OUT, "published", "text_mot_match", "model"), exist_ok=True)
    os.makedirs(os.path.join(OUT, "published", "glove"), exist_ok=True)
    os.makedirs(os.path.join(OUT, "published", "meta"), exist_ok=True)
    os.makedirs(os.path.join(OUT, "legacy"), exist_ok=True)
    torch.save(state, os.path.join(OUT, "published", "text_mot_match", "model", "finest.tar"))
    torch.save(state, os.path.join(OUT, "legacy", "finest.tar"), _use_new_zipfile_serialization=False)

    vectors = rng.standard_normal((len(WORDS), DIM_WORD)).astype(np.float32)
    word2idx = {w: i for i, w in enumerate(WORDS)}
    np.save(os.path.join(OUT, "published", "glove", "our_vab_data.npy"), vectors)
    with open(os.path.join(OUT, "published", "glove", "our_vab_words.pkl"), "wb") as f:
        pickle.dump(WORDS, f)
    with open(os.path.join(OUT, "published", "glove", "our_vab_idx.pkl"), "wb") as f:
        pickle.dump(word2idx, f)
    mean = rng.standard_normal(DIM_POSE).astype(np.float32) * 0.1
    std = (rng.random(DIM_POSE) + 0.5).astype(np.float32)
    np.save(os.path.join(OUT, "published", "meta", "mean.npy"), mean)
    np.save(os.path.join(OUT, "published", "meta", "std.npy"), std)

    # Text: as Text2MotionDataset.__getitem__ and get_co_embeddings.
    w2v = WordVectorizer(vectors, WORDS, word2idx)
    word_embs, pos_ohots, lens = [], [], []
    for line in CAPTIONS:
        tokens = line.split("#")[1].split(" ")
        if len(tokens) < MAX_TEXT_LEN:
            tokens = ["sos/OTHER"] + tokens + ["eos/OTHER"]
            sent_len = len(tokens)
            tokens = tokens + ["unk/OTHER"] * (MAX_TEXT_LEN + 2 - sent_len)
        else:
            tokens = tokens[:MAX_TEXT_LEN]
            tokens = ["sos/OTHER"] + tokens + ["eos/OTHER"]
            sent_len = len(tokens)
        pairs = [w2v[t] for t in tokens]
        word_embs.append(np.stack([p[0] for p in pairs]))
        pos_ohots.append(np.stack([p[1] for p in pairs]))
        lens.append(sent_len)
    order = np.argsort(lens)[::-1].copy()
    with torch.no_grad():
        text.eval()
        emb = text(torch.tensor(np.stack(word_embs)[order]).float(), torch.tensor(np.stack(pos_ohots)[order]).float(),
                   torch.tensor(np.array(lens)[order]))
    text_embeddings = np.zeros((len(CAPTIONS), COEMB), np.float32)
    text_embeddings[order] = emb.numpy()

    # Motion: raw features, normalised, cut to a multiple of 4 from the start, zero-padded.
    raw = [(rng.standard_normal((n, DIM_POSE)) * 0.5 + 0.2).astype(np.float32) for n in MOTION_FRAMES]
    m_lens = np.array([n // UNIT * UNIT for n in MOTION_FRAMES])
    padded = np.zeros((len(raw), 196, DIM_POSE), np.float32)
    for i, (r, n) in enumerate(zip(raw, m_lens)):
        padded[i, :n] = ((r - mean) / std)[:n]
    align = np.argsort(m_lens)[::-1].copy()
    with torch.no_grad():
        mov.eval()
        motion.eval()
        movements = mov(torch.tensor(padded[align][..., :-4]))
        emb = motion(movements, torch.tensor(m_lens[align] // UNIT))
    motion_embeddings = np.zeros((len(raw), COEMB), np.float32)
    motion_embeddings[align] = emb.numpy()

    inputs = os.path.join(OUT, "inputs")
    os.makedirs(inputs, exist_ok=True)
    with open(os.path.join(inputs, "captions.txt"), "w") as f:
        f.write("\n".join(CAPTIONS) + "\n")
    for i, r in enumerate(raw):
        np.save(os.path.join(inputs, f"motion_{i}.npy"), r)
    np.save(os.path.join(OUT, "text_embeddings.npy"), text_embeddings)
    np.save(os.path.join(OUT, "motion_embeddings.npy"), motion_embeddings)
    with open(os.path.join(OUT, "versions.json"), "w") as f:
        json.dump({"torch": torch.__version__, "numpy": np.__version__}, f)
    print("text", text_embeddings.shape, "motion", motion_embeddings.shape)


if __name__ == "__main__":
    main()
