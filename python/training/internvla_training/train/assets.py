"""The demo policy's VLM assets and network: a small byte-level BPE `tokenizer.json` trained for the
task with the `tokenizers` package (Qwen's special tokens after the base vocabulary, as in the
tokenize fixtures), the Qwen3.5 chat template, a preprocessor config that downsamples each 224² view
(max_pixels), and the tiny Qwen3.5 text/vision configs of the A1.5 architecture.
"""

from __future__ import annotations

import dataclasses
import json
import random
import shutil
from pathlib import Path

import torch

from internvla_ref.prompt import NUM_ACTION_TOKENS, SYSTEM_MESSAGE, ensure_action_tokens

from .. import a15
from ..environment import FIXTURES
from ..fixtures.tokenize import NON_SPECIAL, QWEN_SPLIT, SPECIAL

TEMPLATE = FIXTURES / "tokenize" / "templates" / "qwen3_5_2b.jinja"
L, F = a15.LINEAR, a15.FULL


@dataclasses.dataclass
class ModelSize:
    """Widths and depths of the tiny A1.5 (same architecture as the 2B: GDN + gated attention, mRoPE
    vision tower with a 2×2 merger, an expert with the VLM's layer pattern)."""
    hidden: int = 64
    intermediate: int = 128
    # Two full-attention layers, not one: the images come before the instruction in the prompt
    # (causal), so a VLM with a single full-attention layer hands the expert K/V in which no
    # image token knows which block is named, and the expert's own single attention hop cannot
    # both read the instruction and find its block. With L F L F the expert's first hop reads
    # the instruction, its second finds the block (measured: with (L, F) the demo ignored its
    # inputs; with (L, F, L, F) and everything else equal CE fell to 2.5 from 3).
    layer_types: tuple[str, ...] = (L, F, L, F)
    heads: int = 2
    kv_heads: int = 1
    head_dim: int = 32
    linear_k_heads: int = 1
    linear_v_heads: int = 2
    linear_k_dim: int = 16
    linear_v_dim: int = 16
    vision_depth: int = 1
    vision_hidden: int = 48
    vision_heads: int = 2
    patch: int = 14
    view_pixels: int = 112  # each 224² view is downsampled to view_pixels² (max_pixels) → (112/28)² = 16 tokens
    expert_hidden: int = 48
    expert_intermediate: int = 96
    vocab: int = 600  # BPE merges budget before the special tokens
    # The state is zero-padded to this many values before binning (config.json `max_state_dim`;
    # the official 32). Each padded value is three prompt tokens, so a 2-joint arm at 32 carries
    # 90 tokens of zeros.
    max_state_dim: int = 32
    # The std of the VLM text model's N(0, σ) weight init (config `initializer_range`; HF's
    # default 0.02).
    initializer_range: float = 0.02

    def text_config(self, vocab_size: int) -> dict:
        return dict(vocab_size=vocab_size, hidden_size=self.hidden, intermediate_size=self.intermediate,
                    num_hidden_layers=len(self.layer_types), layer_types=list(self.layer_types),
                    num_attention_heads=self.heads, num_key_value_heads=self.kv_heads, head_dim=self.head_dim,
                    linear_num_key_heads=self.linear_k_heads, linear_num_value_heads=self.linear_v_heads,
                    linear_key_head_dim=self.linear_k_dim, linear_value_head_dim=self.linear_v_dim,
                    linear_conv_kernel_dim=4, rms_norm_eps=1e-6, tie_word_embeddings=True,
                    max_position_embeddings=4096, initializer_range=self.initializer_range,
                    rope_parameters=dict(rope_type="default", rope_theta=10_000.0, partial_rotary_factor=0.5,
                                         mrope_section=self.mrope_section(), mrope_interleaved=True))

    def mrope_section(self) -> list[int]:
        """(t, h, w) frequency counts that sum to the rotary half-width head_dim · 0.5 / 2, as the Rust
        loader requires: [4, 2, 2] for head_dim 32, [2, 1, 1] for 16."""
        half = self.head_dim // 4
        return [half - 2 * (half // 4), half // 4, half // 4]

    def vision_config(self) -> dict:
        side = 224 // self.patch  # position table sized for the largest (224²) view
        return dict(depth=self.vision_depth, hidden_size=self.vision_hidden, intermediate_size=2 * self.vision_hidden,
                    num_heads=self.vision_heads, patch_size=self.patch, temporal_patch_size=2, spatial_merge_size=2,
                    out_hidden_size=self.hidden, num_position_embeddings=side * side, hidden_act="gelu_pytorch_tanh")

    def processor_config(self) -> dict:
        return dict(size={"shortest_edge": 56 * 56, "longest_edge": self.view_pixels ** 2}, patch_size=self.patch,
                    temporal_patch_size=2, merge_size=2)


def train_text_tokenizer(corpus: list[str], out_dir: Path, vocab: int) -> None:
    """Byte-level BPE (NFC, Qwen2 split regex) trained on `corpus`, Qwen's special tokens appended,
    tokenizer_config.json (pad <|endoftext|>, right padding) and the Qwen3.5-2B chat template."""
    from tokenizers import AddedToken, Regex, Tokenizer, decoders, models, normalizers, pre_tokenizers
    from tokenizers import processors, trainers

    tok = Tokenizer(models.BPE())
    tok.normalizer = normalizers.NFC()
    tok.pre_tokenizer = pre_tokenizers.Sequence([
        pre_tokenizers.Split(Regex(QWEN_SPLIT), behavior="isolated", invert=False),
        pre_tokenizers.ByteLevel(add_prefix_space=False, use_regex=False),
    ])
    tok.decoder = decoders.ByteLevel()
    tok.post_processor = processors.ByteLevel(trim_offsets=False)
    trainer = trainers.BpeTrainer(vocab_size=vocab, min_frequency=2, show_progress=False,
                                  initial_alphabet=pre_tokenizers.ByteLevel.alphabet(), special_tokens=[])
    tok.train_from_iterator(corpus, trainer=trainer)
    tok.add_special_tokens([AddedToken(t, special=True, normalized=False) for t in SPECIAL])
    tok.add_tokens([AddedToken(t, special=False, normalized=False) for t in NON_SPECIAL])
    out_dir.mkdir(parents=True, exist_ok=True)
    tok.save(str(out_dir / "tokenizer.json"))
    (out_dir / "tokenizer_config.json").write_text(json.dumps({
        "tokenizer_class": "PreTrainedTokenizerFast", "eos_token": "<|im_end|>", "pad_token": "<|endoftext|>",
        "padding_side": "right", "model_max_length": 262144, "clean_up_tokenization_spaces": False,
        "split_special_tokens": False}, indent=2) + "\n")
    shutil.copyfile(TEMPLATE, out_dir / "chat_template.jinja")


def check_single_tokens(tokenizer_dir: Path, words: tuple[str, ...] | list[str]) -> None:
    """Raises ValueError naming each word of `words` that the tokenizer in `tokenizer_dir` splits into
    more than one token. Checked as a bare word, the form the answers take: an assistant turn starts
    after the chat template's "\n\n", which the split regex keeps apart."""
    from tokenizers import Tokenizer
    tok = Tokenizer.from_file(str(tokenizer_dir / "tokenizer.json"))
    pieces = {w: tok.encode(w, add_special_tokens=False).tokens for w in words}
    split = {w: t for w, t in pieces.items() if len(t) != 1}
    if split:
        raise ValueError("the task tokenizer splits words that must be one token: "
                         + "; ".join(f"{w!r} → {t}" for w, t in split.items()))


def task_corpus(texts: list[str], seed: int) -> list[str]:
    """The tokenizer's training text: the task/subtask/VQA strings, prompt scaffolding and state bins."""
    rng = random.Random(seed)
    lines = list(texts) * 5
    lines += [SYSTEM_MESSAGE] * 50
    lines += ["Task: x; Control Mode: <joint>; State: 1 2; Output: <Subtask, Action>",
              "Output: <SubTask, Action>", "Output: <Action>", "Output: <SubTask>"] * 50
    for _ in range(400):
        lines.append("State: " + " ".join(str(rng.randint(-1, 255)) for _ in range(rng.randint(4, 32))))
    lines += ["system user assistant", "<think>\n\n</think>\n\n"] * 20
    return lines


def sincos_position_table(side: int, dim: int, period: float = 100.0) -> torch.Tensor:
    """[side², dim] 2-D sine-cosine positions (row-major grid, as the vision tower's table): the first
    half of the channels encodes the row, the second the column, each as sin/cos pairs at
    frequencies 1 … 1/period (MAE's table with a period that suits a 16-wide grid). Entries in
    [-1, 1], about the patch embedding's scale; smooth, so the tower's bilinear interpolation to
    smaller grids keeps it."""
    quarter = dim // 4
    if quarter == 0:
        raise ValueError(f"position table width {dim}: needs at least 4 channels")
    freqs = period ** (-torch.arange(quarter, dtype=torch.float64) / max(1, quarter - 1))
    coords = torch.arange(side, dtype=torch.float64)
    rows, cols = torch.meshgrid(coords, coords, indexing="ij")
    parts = []
    for c in (rows.reshape(-1), cols.reshape(-1)):
        angle = c[:, None] * freqs[None, :]
        parts += [angle.sin(), angle.cos()]
    table = torch.cat(parts, dim=1)
    if table.shape[1] < dim:  # dim not a multiple of 4: the spare channels stay zero
        table = torch.cat([table, torch.zeros(side * side, dim - table.shape[1], dtype=table.dtype)], dim=1)
    return table.float()


def build_policy(size: ModelSize, tokenizer_dir: Path, vlm_dir: Path, embodiment: a15.Embodiment, stats: dict,
                 wan_dim: int, seed: int) -> a15.A15Policy:
    """A freshly initialised f32 policy (transformers' own init, seeded) whose vlm/ assets are written
    to `vlm_dir`; the same object the reference runs at eval time."""
    if size.max_state_dim < embodiment.state_dim:
        raise ValueError(f"max_state_dim {size.max_state_dim} is below the embodiment's {embodiment.state_dim} "
                         f"state values: the prompt would cut the state")
    tok_len = len(json.loads((tokenizer_dir / "tokenizer.json").read_text())["model"]["vocab"])
    text = size.text_config(vocab_size=tok_len + len(SPECIAL) + len(NON_SPECIAL))
    vlm_cfg = a15.write_vlm_assets(text, size.vision_config(), size.processor_config(), vlm_dir, tokenizer_dir)
    from transformers import AutoTokenizer
    tok = AutoTokenizer.from_pretrained(str(vlm_dir))
    assert len(tok) == text["vocab_size"], (len(tok), text["vocab_size"])
    action_min = ensure_action_tokens(tok)
    action_max = action_min + NUM_ACTION_TOKENS - 1
    policy_cfg = dict(a15.POLICY_CONFIG_DEFAULTS)
    policy_cfg.update({
        "action_expert_hidden_size": size.expert_hidden, "action_expert_intermediate_size": size.expert_intermediate,
        "dtype": "float32", "action_token_min": action_min, "action_token_max": action_max,
        "max_state_dim": size.max_state_dim,
        "input_features": {"observation.state": {"type": "STATE", "shape": [embodiment.state_dim]},
                           **{f"observation.images.image{i}": {"type": "VISUAL", "shape": [3, 224, 224]}
                              for i in range(len(embodiment.cameras))}},
    })
    rows = a15.resized_vocab(len(tok), action_max, text["vocab_size"])
    torch.manual_seed(seed)
    net = a15.build_net(policy_cfg, vlm_cfg, rows, wan_dim)
    with torch.no_grad():  # small foresight tokens; the rest keeps transformers' init
        net.model.learnable_tokens.normal_(0.0, 0.02)
        # The vision tower's learned position table: a 2-D sine-cosine table instead of N(0, 0.02).
        # At N(0, 0.02) the position signal is ~25× below the patch embedding (rms ~0.5 over
        # 1176 pixel inputs) and its gradient ~1e-6, so a tiny tower trained from scratch never
        # tells the LM where a block is (measured: with one block on the table, the VLM named
        # its row at chance after 800 CE steps).
        pos = net.model.qwen3_5_with_expert.qwen3_5.model.visual.pos_embed.weight
        pos.copy_(sincos_position_table(int(round(pos.shape[0] ** 0.5)), pos.shape[1]))
    return a15.A15Policy(net.train(), policy_cfg, vlm_cfg, embodiment, stats, vlm_dir)
