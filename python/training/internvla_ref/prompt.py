"""The A1.5 prompt as `InternVLAA15ChatProcessorTransformFn` (transform_internvla_a1_5.py) builds it.

User text: "Task: {task}" [+ "; {language_memory}"] + "; Control Mode: <{mode}>" + "; State: {bins}"
+ "; Output: <...>" (eval: "<Subtask, Action>"; training: "<SubTask, Action>", "<Action>",
"<SubTask>", or nothing for unlabeled samples). Messages: system string, user content
[{"type": "image"} per valid view..., {"type": "text", ...}], and for labeled training samples an
assistant turn [{"type": "text", "text": assistant_text}], rendered with the tokenizer's chat
template by transformers' `apply_chat_template`. The Qwen3-VL processor then replaces every
`<|image_pad|>` by one per image token (64 for a 256x256 view) before tokenizing; `expand_and_tokenize`
does the same text replacement without the image processor.
"""

from __future__ import annotations

from .state import MAX_STATE_DIM, state_text

SYSTEM_MESSAGE = "You are a helpful physical assistant."
EVAL_OUTPUT = "<Subtask, Action>"  # the eval branch's output request (training says "<SubTask, Action>")
IMAGE_TOKEN = "<|image_pad|>"
VISION_START = "<|vision_start|>"
VISION_END = "<|vision_end|>"
IMAGE_TOKENS_PER_VIEW = 64
NUM_ACTION_TOKENS = 2048

LABEL_NONE, LABEL_TEXT, LABEL_FAST, LABEL_BOTH = 0, 1, 2, 3


def action_token(k: int) -> str:
    return f"<robot_action_{k}>"


def ensure_action_tokens(tokenizer) -> int:
    """`ensure_qwen35_action_tokens`, with the base length read from the tokenizer.

    Returns the id of `<robot_action_0>` (248077 for the real Qwen3.5 tokenizer)."""
    tokens = [action_token(k) for k in range(NUM_ACTION_TOKENS)]
    vocab = tokenizer.get_vocab()
    has_first = tokens[0] in vocab
    if has_first and not all(t in vocab for t in tokens):
        raise ValueError("tokenizer has a partial set of robot action tokens")
    base = len(tokenizer) if not has_first else tokenizer.convert_tokens_to_ids(tokens[0])
    if not has_first:
        tokenizer.add_special_tokens({"additional_special_tokens": tokens})
    ids = tokenizer.convert_tokens_to_ids(tokens)
    if ids != list(range(base, base + NUM_ACTION_TOKENS)):
        raise ValueError("robot action token ids are not contiguous")
    return base


def user_text(task: str, state, mode: str = "joint", language_memory: str | None = None,
              output: str | None = EVAL_OUTPUT, max_state_dim: int = MAX_STATE_DIM,
              tokenize_state: bool = True) -> str:
    text = "Task: " + str(task)
    memory = str(language_memory or "").strip()
    if memory:
        text = text + "; " + memory
    text = text + "; " + f"Control Mode: <{mode}>"
    if tokenize_state and state is not None:
        text = text + "; " + state_text(state, max_state_dim)
    if output:
        text = text + "; Output: " + output
    return text


def messages(num_images: int, text: str, assistant_text: str | None = None) -> list[dict]:
    content = [{"type": "image"} for _ in range(num_images)]
    content.append({"type": "text", "text": text})
    out = [{"role": "system", "content": SYSTEM_MESSAGE}, {"role": "user", "content": content}]
    if assistant_text is not None:
        out.append({"role": "assistant", "content": [{"type": "text", "text": assistant_text}]})
    return out


def render(tokenizer, template: str, msgs: list[dict], add_generation_prompt: bool,
           enable_thinking: bool | None = None) -> str:
    kwargs = {} if enable_thinking is None else {"enable_thinking": enable_thinking}
    return tokenizer.apply_chat_template(
        msgs, chat_template=template, tokenize=False,
        add_generation_prompt=add_generation_prompt, **kwargs)


def expand_and_tokenize(tokenizer, text: str, image_tokens: int = IMAGE_TOKENS_PER_VIEW, **kwargs):
    """Processor-style expansion: each `<|image_pad|>` becomes `image_tokens` of them, then tokenize."""
    expanded = text.replace(IMAGE_TOKEN, "<|placeholder|>" * image_tokens).replace(
        "<|placeholder|>", IMAGE_TOKEN)
    return tokenizer(expanded, **kwargs)


def _mask_missing_views(input_ids, attention_mask, labels, views, tokenizer):
    """The official loop that masks vision blocks of missing slots, indexing blocks by position."""
    vs = tokenizer.convert_tokens_to_ids(VISION_START)
    ve = tokenizer.convert_tokens_to_ids(VISION_END)
    vs_pos = [i for i, t in enumerate(input_ids) if t == vs]
    ve_pos = [i for i, t in enumerate(input_ids) if t == ve]
    valid = [i for i, ok in enumerate(views) if ok]
    for i in range(min(len(views), len(vs_pos), len(ve_pos))):
        if i not in valid:
            for j in range(vs_pos[i], ve_pos[i] + 1):
                attention_mask[j] = 0
                labels[j] = -100


def eval_prompt(tokenizer, template: str, task: str, state, views=(True,), mode: str = "joint",
                language_memory: str | None = None, enable_thinking: bool | None = None,
                image_tokens: int = IMAGE_TOKENS_PER_VIEW, max_state_dim: int = MAX_STATE_DIM) -> dict:
    text_user = user_text(task, state, mode, language_memory, "<Subtask, Action>", max_state_dim)
    msgs = messages(sum(bool(v) for v in views), text_user)
    text = render(tokenizer, template, msgs, True, enable_thinking)
    enc = expand_and_tokenize(tokenizer, text, image_tokens)
    input_ids = list(enc["input_ids"])
    attention_mask = list(enc["attention_mask"])
    labels = [-100] * len(input_ids)
    _mask_missing_views(input_ids, attention_mask, labels, list(views), tokenizer)
    return {"text": text, "input_ids": input_ids, "attention_mask": attention_mask}


def training_sample(tokenizer, template: str, task: str, state, views=(True,), mode: str = "joint",
                    subtask: str | None = None, fast_ids: list[int] | None = None,
                    language_memory: str | None = None, max_length: int = 650,
                    enable_thinking: bool | None = None, image_tokens: int = IMAGE_TOKENS_PER_VIEW,
                    max_state_dim: int = MAX_STATE_DIM) -> dict:
    """The train-mode branch of the official `__call__` for one sample."""
    action_min = tokenizer.convert_tokens_to_ids(action_token(0))
    action_max = action_min + NUM_ACTION_TOKENS - 1
    action_text = "".join(action_token(k) for k in (fast_ids or []))
    has_fast = action_text.strip() != ""
    has_sub = subtask is not None and str(subtask).strip() != ""
    mode_label = (LABEL_BOTH if has_fast and has_sub else LABEL_FAST if has_fast
                  else LABEL_TEXT if has_sub else LABEL_NONE)
    output = {LABEL_BOTH: "<SubTask, Action>", LABEL_FAST: "<Action>", LABEL_TEXT: "<SubTask>",
              LABEL_NONE: None}[mode_label]
    assistant = {LABEL_BOTH: f"{subtask}; {action_text}", LABEL_FAST: action_text,
                 LABEL_TEXT: f"{subtask}", LABEL_NONE: None}[mode_label]
    text_user = user_text(task, state, mode, language_memory, output, max_state_dim)
    n_img = sum(bool(v) for v in views)
    pad = dict(padding="max_length", max_length=max_length, truncation=True)
    if mode_label != LABEL_NONE:
        text = render(tokenizer, template, messages(n_img, text_user, assistant), False, enable_thinking)
        enc = expand_and_tokenize(tokenizer, text, image_tokens, **pad)
        input_ids = list(enc["input_ids"])
        attention_mask = list(enc["attention_mask"])
        labels = list(input_ids)
        if mode_label == LABEL_FAST:
            act = [i for i, t in enumerate(input_ids) if action_min <= t <= action_max]
            cut = act[0] if act else len(labels)
            labels[:cut] = [-100] * cut
        else:
            prompt = render(tokenizer, template, messages(n_img, text_user), True, enable_thinking)
            prompt_len = len(expand_and_tokenize(tokenizer, prompt, image_tokens)["input_ids"])
            cut = min(prompt_len, len(labels))
            labels[:cut] = [-100] * cut
        labels = [-100 if m == 0 else l for l, m in zip(labels, attention_mask)]
    else:
        text = render(tokenizer, template, messages(n_img, text_user), False, enable_thinking)
        enc = expand_and_tokenize(tokenizer, text, image_tokens, **pad)
        input_ids = list(enc["input_ids"])
        attention_mask = list(enc["attention_mask"])
        labels = [-100] * len(input_ids)
    _mask_missing_views(input_ids, attention_mask, labels, list(views), tokenizer)
    fast_mask = [False] * len(input_ids)
    if mode_label in (LABEL_FAST, LABEL_BOTH):
        act = [i for i, t in enumerate(input_ids) if action_min <= t <= action_max]
        if act:
            for j in range(act[0], len(input_ids)):
                fast_mask[j] = bool(attention_mask[j])
    return {"text": text, "input_ids": input_ids, "attention_mask": attention_mask,
            "labels": labels, "fast_token_mask": fast_mask, "label_mode": mode_label}
