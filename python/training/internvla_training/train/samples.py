"""Training samples → model inputs in the official training layout (spec/official_model.md §3.3,
§3.4, §5; transform_internvla_a1_5.py train branch, `internvla_ref.prompt.training_sample`).

A robot sample is `{"images": {camera: uint8 [H, W, 3]}, "state": f32 [S], "actions": f32 [50, A],
"task": str}` plus optionally `"subtask": str`, `"video": uint8 [5, H, W, 3]` (the primary camera at
the chunk offsets of §7) and `"episode"`, `"frame"` (named in errors). A VQA sample is
`{"images": …, "question": str, "answer": str}`. A place-label sample is a robot sample without
`"actions"`: the robot prompt with only its subtask labelled (no FAST tokens, no expert).

Robot samples are rendered with the assistant turn `{subtask}; {FAST tokens}` (or the FAST tokens
alone) and labelled from the first assistant token (label mode BOTH) or the first FAST token (FAST);
VQA samples put the question as the task and label the answer. `Batch.fast_start` is the index of
the first FAST token: the expert sees prefix columns [0, fast_start) and its positions are anchored
at the token before it (M 642-655, 1160-1182), so a sample without subtask gives the expert exactly
the inference prefix.
"""

from __future__ import annotations

import dataclasses
from collections import Counter

import numpy as np
import torch

from internvla_ref import prompt
from ..a15.processing import normalize, resize_with_pad, u8_to_float

IGNORE = -100


class BadSample(ValueError):
    """A sample that cannot be trained on; the message names the episode, frame and field."""


def where(sample: dict) -> str:
    return f"episode {sample.get('episode', '?')} frame {sample.get('frame', '?')}"


def check_robot_sample(sample: dict, cameras: list[str], state_dim: int, action_dim: int, chunk: int) -> None:
    """Raises BadSample naming the episode, frame and field on the errors the issue lists."""
    at = where(sample)
    images = sample.get("images") or {}
    missing = [c for c in cameras[:1] if c not in images]
    if missing:
        raise BadSample(f"{at}: images lacks the primary camera {missing[0]!r} (has {sorted(images)})")
    for name, img in images.items():
        if not (isinstance(img, np.ndarray) and img.dtype == np.uint8 and img.ndim == 3 and img.shape[2] == 3):
            raise BadSample(f"{at}: images[{name!r}] must be uint8 [H, W, 3], got "
                            f"{getattr(img, 'dtype', type(img))} {getattr(img, 'shape', '')}")
    state = np.asarray(sample.get("state"), dtype=np.float32)
    if state.ndim != 1 or state.shape[0] != state_dim:
        raise BadSample(f"{at}: state has shape {list(state.shape)}, expected [{state_dim}]")
    if not np.all(np.isfinite(state)):
        raise BadSample(f"{at}: state has non-finite values at {np.flatnonzero(~np.isfinite(state)).tolist()}")
    actions = np.asarray(sample.get("actions"), dtype=np.float32)
    if actions.ndim != 2 or actions.shape != (chunk, action_dim):
        raise BadSample(f"{at}: actions has shape {list(actions.shape)}, expected [{chunk}, {action_dim}]")
    if not np.all(np.isfinite(actions)):
        bad = np.argwhere(~np.isfinite(actions))[0].tolist()
        raise BadSample(f"{at}: actions has non-finite values (first at step {bad[0]}, dim {bad[1]})")


class SkipLog:
    """Counts skipped samples by reason; training never drops data silently."""

    def __init__(self):
        self.counts: Counter[str] = Counter()
        self.first: dict[str, str] = {}

    def skip(self, reason: str, message: str) -> None:
        self.counts[reason] += 1
        self.first.setdefault(reason, message)

    def report(self) -> str:
        if not self.counts:
            return "skipped samples: none"
        return "skipped samples: " + "; ".join(f"{n} × {r} (first: {self.first[r]})"
                                               for r, n in sorted(self.counts.items()))


@dataclasses.dataclass
class Batch:
    input_ids: torch.Tensor  # [B, P] right-padded
    attention_mask: torch.Tensor  # [B, P]
    labels: torch.Tensor  # [B, P], IGNORE outside the label tokens
    mm_token_type_ids: torch.Tensor
    pixel_values: torch.Tensor
    image_grid_thw: torch.Tensor
    positions: torch.Tensor  # [3, B, P] mRoPE positions (get_rope_index)
    fast_start: torch.Tensor  # [B] first FAST token, -1 for VQA rows
    # [B] the first prefix column the expert may not see (its positions are anchored at the column
    # before): fast_start (the official rule: a subtask in the assistant turn is in the expert's
    # prefix), or, with `Batcher.inference_prefix`, the generation prompt's end; -1 for VQA rows
    expert_end: torch.Tensor
    actions: torch.Tensor  # [B, 50, max_action_dim] normalised, reordered, zero-padded (zeros for VQA)
    robot: torch.Tensor  # [B] bool: rows with an action target
    video: torch.Tensor | None  # [B, 5, 3, H, W] float in [0, 1] of the robot rows with a clip, or None
    video_rows: torch.Tensor  # [B] bool: rows whose clip is in `video`
    task_ids: list[list[int]]  # token ids of each task (stage 0's context)
    video_keys: list[tuple]  # (episode, frame) of each clip in `video` (the latents are cached by it)


class Batcher:
    """Builds `Batch`es with the policy's processor, FAST tokenizer, embodiment and stats."""

    def __init__(self, policy, fast, subtask_prob: float = 0.5, seed: int = 0, inference_prefix: bool = False):
        """`inference_prefix`: robot samples get the prompt of inference (the eval output request
        `prompt.EVAL_OUTPUT`, whatever the assistant turn holds) and the expert reads exactly that
        prompt (`Batch.expert_end` at the generation prompt's end), so a subtask in the assistant
        turn is CE-labelled but hidden from the expert. Off: the official training layout ("<SubTask,
        Action>" or "<Action>", the expert's prefix up to the first FAST token)."""
        self.policy = policy
        self.fast = fast
        self.subtask_prob = subtask_prob
        self.inference_prefix = inference_prefix
        self.rng = np.random.default_rng(seed)
        self.processor = policy.processor
        self.tokenizer = policy.processor.tokenizer
        self.action_min = policy.action_token_min
        self.image_token_id = self.tokenizer.convert_tokens_to_ids(prompt.IMAGE_TOKEN)
        self.pixel_cache: dict = {}
        self.cache_limit = 20_000

    def _draw(self, generator: torch.Generator | None) -> float:
        """U(0, 1) from the step's generator when given (exact resumes), else the batcher's own."""
        return float(torch.rand(1, generator=generator)) if generator is not None else float(self.rng.random())

    def normalized_actions(self, sample: dict) -> np.ndarray:
        """[50, A] raw → [50, A] in model units: minus the state on delta dims, then mean/std."""
        emb = self.policy.embodiment
        a = np.asarray(sample["actions"], dtype=np.float32)
        state = np.asarray(sample["state"], dtype=np.float32)
        delta = np.asarray(emb.action_delta, dtype=bool)
        a = a - np.where(delta, state, np.float32(0.0))[None, :]
        return normalize(a, self.policy.action_stats, emb.normalization)

    def _views(self, sample: dict) -> list[torch.Tensor]:
        images = sample["images"]
        return [resize_with_pad(u8_to_float(images[c])) for c in self.policy.embodiment.cameras if c in images]

    def _render(self, n_views: int, user: str, assistant: str) -> tuple[str, str]:
        """(the chat text with `assistant` as the answer, the same prompt with the generation prompt
        added: the text the labels start after)."""
        template = self.processor.chat_template
        full = prompt.render(self.tokenizer, template, prompt.messages(n_views, user, assistant), False)
        head = prompt.render(self.tokenizer, template, prompt.messages(n_views, user), True)
        assert full.startswith(head), "the training text must start with its generation prompt"
        return full, head

    def _texts(self, sample: dict, n_views: int, generator: torch.Generator | None = None
               ) -> tuple[str, str, np.ndarray | None]:
        """(full training text, the prompt it starts with (generation prompt added), actions)."""
        emb, cfg = self.policy.embodiment, self.policy.config
        if "answer" in sample:  # VQA: the question takes the task's place, no state, answer labelled
            question = sample.get("question", sample.get("task", ""))
            user = prompt.user_text(question, None, sample.get("mode", emb.control_mode), output="<SubTask>",
                                    tokenize_state=False)
            return *self._render(n_views, user, sample["answer"]), None
        state = np.asarray(sample["state"], dtype=np.float32)
        max_dim = cfg["max_state_dim"]
        normalized = np.zeros(max_dim, dtype=np.float32)
        normalized[: emb.state_dim] = normalize(state, self.policy.state_stats, emb.normalization)
        if "actions" not in sample:  # a robot prompt labelled with its subtask alone (LABEL_TEXT)
            output = prompt.EVAL_OUTPUT if self.inference_prefix else "<SubTask>"
            user = prompt.user_text(sample["task"], normalized, emb.control_mode, output=output, max_state_dim=max_dim)
            return *self._render(n_views, user, sample["subtask"]), None
        actions = self.normalized_actions(sample)
        fast_ids = self.fast.encode(actions.astype(np.float64))
        bad = [k for k in fast_ids if not 0 <= k < prompt.NUM_ACTION_TOKENS]
        if bad:
            raise BadSample(f"{where(sample)}: FAST id {bad[0]} outside the {prompt.NUM_ACTION_TOKENS} action tokens")
        action_text = "".join(prompt.action_token(k) for k in fast_ids)
        subtask = sample.get("subtask")
        use_sub = bool(subtask) and self._draw(generator) < self.subtask_prob
        output = prompt.EVAL_OUTPUT if self.inference_prefix else "<SubTask, Action>" if use_sub else "<Action>"
        assistant = f"{subtask}; {action_text}" if use_sub else action_text
        user = prompt.user_text(sample["task"], normalized, emb.control_mode, output=output, max_state_dim=max_dim)
        return *self._render(n_views, user, assistant), actions

    def pixels(self, sample: dict) -> tuple[list[torch.Tensor], list[torch.Tensor]]:
        """Per view (pixel_values, image_grid_thw) from the Qwen image processor, cached per
        (episode, frame) since a frame is drawn many times."""
        key = (sample.get("episode"), sample.get("frame"), "answer" in sample)
        if key[0] is not None and key in self.pixel_cache:
            return self.pixel_cache[key]
        views = self._views(sample)
        out = self.processor.image_processor(images=views, do_rescale=False, return_tensors="pt")
        merge2 = self.processor.image_processor.merge_size ** 2
        sizes = [int(g.prod()) for g in out["image_grid_thw"]]
        values = list(torch.split(out["pixel_values"], sizes))
        grids = list(out["image_grid_thw"])
        assert all(s % merge2 == 0 for s in sizes)
        if key[0] is not None and len(self.pixel_cache) < self.cache_limit:
            self.pixel_cache[key] = (values, grids)
        return values, grids

    def make(self, samples: list[dict], generator: torch.Generator | None = None) -> Batch:
        """The processor's output (Qwen3VLProcessor: image pads expanded, right padding), built from
        cached per-view image-processor outputs and the tokenizer (the same ids; tested). The
        subtask-or-not draw comes from `generator` when given (the step's, for exact resumes)."""
        cfg = self.policy.config
        n_views, texts, heads, actions, pix, grids = [], [], [], [], [], []
        merge2 = self.processor.image_processor.merge_size ** 2
        expanded = []
        for s in samples:
            values, grid = self.pixels(s)
            full, head, a = self._texts(s, len(values), generator)
            n_views.append(len(values))
            texts.append(full)
            heads.append(head)
            actions.append(a)
            pix += values
            grids += grid
            expanded.append(_expand(full, [int(g.prod()) // merge2 for g in grid]))
        enc = self.tokenizer(expanded, padding=True, return_tensors="pt", add_special_tokens=False)
        ids, attn = enc["input_ids"], enc["attention_mask"]
        mm = (ids == self.image_token_id).to(torch.int64) * attn
        grid = torch.stack(grids)
        enc = {"pixel_values": torch.cat(pix), "mm_token_type_ids": mm}
        merge = self.processor.image_processor.merge_size
        labels = ids.clone()
        labels[attn == 0] = IGNORE
        fast_start = torch.full((len(samples),), -1, dtype=torch.int64)
        expert_end = torch.full((len(samples),), -1, dtype=torch.int64)
        grid_i = 0
        for b, s in enumerate(samples):
            per_view = [int(grid[grid_i + k].prod()) // merge ** 2 for k in range(n_views[b])]
            grid_i += n_views[b]
            head_len = _expanded_len(self.tokenizer, heads[b], per_view)
            row = ids[b]
            is_fast = (row >= self.action_min) & (row < self.action_min + prompt.NUM_ACTION_TOKENS)
            if actions[b] is not None:
                first = int(torch.nonzero(is_fast)[0]) if bool(is_fast.any()) else -1
                if first < 0:
                    raise BadSample(f"{where(s)}: no FAST token survived tokenization")
                fast_start[b] = first
                expert_end[b] = head_len if self.inference_prefix else first
                # label mode FAST labels from the first FAST token, BOTH from the assistant text;
                # a sample with "label_subtask": False keeps its subtask in the text, unlabelled
                fast_only = texts[b][len(heads[b]):].startswith("<robot_action_") or not s.get("label_subtask", True)
                cut = first if fast_only else head_len
            else:
                cut = head_len
            labels[b, :cut] = IGNORE
        positions, _ = self.policy.net.vlm.model.get_rope_index(ids, enc["mm_token_type_ids"], image_grid_thw=grid,
                                                                attention_mask=attn)
        robot = torch.tensor([a is not None for a in actions])
        act = torch.zeros(len(samples), cfg["chunk_size"], cfg["max_action_dim"])
        reorder = self.policy.embodiment.action_reorder
        for b, a in enumerate(actions):
            if a is not None:
                act[b][:, reorder] = torch.from_numpy(a)
        video_rows = torch.tensor([a is not None and s.get("video") is not None for s, a in zip(samples, actions)])
        video = None
        if bool(video_rows.any()):
            clips = [torch.from_numpy(np.asarray(s["video"])).permute(0, 3, 1, 2).float() / 255.0
                     for s, keep in zip(samples, video_rows) if keep]
            video = torch.stack(clips)
        task_ids = [self.tokenizer(str(s.get("task", s.get("question", ""))), add_special_tokens=False)["input_ids"]
                    for s in samples]
        video_keys = [(s.get("episode"), s.get("frame")) for s, keep in zip(samples, video_rows) if keep]
        return Batch(ids, attn, labels, mm, enc["pixel_values"], grid, positions, fast_start, expert_end,
                     act, robot, video, video_rows, task_ids, video_keys)


def _expand(text: str, per_view: list[int]) -> str:
    """The processor's image-pad expansion: the k-th `<|image_pad|>` becomes per_view[k] of them."""
    parts = text.split(prompt.IMAGE_TOKEN)
    if len(parts) - 1 != len(per_view):
        raise ValueError(f"{len(parts) - 1} image pads in the prompt, {len(per_view)} views")
    return parts[0] + "".join(prompt.IMAGE_TOKEN * n + p for n, p in zip(per_view, parts[1:]))


def _expanded_len(tokenizer, text: str, per_view: list[int]) -> int:
    """Token count of `text` after the image-pad expansion."""
    return len(tokenizer(_expand(text, per_view), add_special_tokens=False)["input_ids"])


def state_action_stats(samples, state_dim: int, action_dim: int, delta: list[bool]) -> dict:
    """stats.json entries (`observation.state`, `action`) from the data: mean, std, min, max, q01,
    q99, count; actions on delta dims are taken relative to the state, as the policy predicts them."""
    states, acts = [], []
    d = np.asarray(delta, dtype=bool)
    for s in samples:
        st = np.asarray(s["state"], dtype=np.float64)
        a = np.asarray(s["actions"], dtype=np.float64)
        states.append(st)
        acts.append(a - np.where(d, st, 0.0)[None, :])
    S = np.stack(states)
    A = np.concatenate(acts)

    def entry(x):
        std = np.maximum(x.std(0), 1e-3)  # a constant dim must not blow up the normalisation
        return {"mean": x.mean(0).tolist(), "std": std.tolist(), "min": x.min(0).tolist(), "max": x.max(0).tolist(),
                "q01": np.quantile(x, 0.01, axis=0).tolist(), "q99": np.quantile(x, 0.99, axis=0).tolist(),
                "count": [int(x.shape[0])]}
    assert S.shape[1] == state_dim and A.shape[1] == action_dim, (S.shape, A.shape)
    return {"observation.state": entry(S), "action": entry(A)}
