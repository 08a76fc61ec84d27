"""`internvla prompt` (Rust, minijinja) against transformers' `apply_chat_template` + tokenization.

Fresh prompts (not the committed vectors): tasks with unicode, 0-3 views, out-of-range states, all
three test templates (Qwen3.5 small, Qwen3.5 large, Qwen3-VL) and the thinking flag.
"""

from __future__ import annotations

import json
import os
import random
import subprocess
from pathlib import Path

import numpy as np
import pytest

from internvla_ref import prompt as P
from internvla_ref.state import state_bins
from internvla_training.environment import FIXTURES, REPO_ROOT

FIX = FIXTURES / "tokenize"
VLM = FIX / "qwen_tiny"
BIN = os.environ.get("INTERNVLA_BIN", str(REPO_ROOT / "target" / "debug" / "internvla"))

pytestmark = pytest.mark.skipif(not Path(BIN).exists(), reason=f"internvla binary not built ({BIN})")

TASKS = ["put the spoon in the cup", "拿起蓝色的杯子", "Öffne die Schublade 🙂", "tab\there and a\nnewline",
         "  spaced  ", "quote \" and backslash \\", "Ελληνικά κείμενα", "x" * 300]


@pytest.fixture(scope="module")
def tok():
    from transformers import PreTrainedTokenizerFast
    t = PreTrainedTokenizerFast(tokenizer_file=str(VLM / "tokenizer.json"), pad_token="<|endoftext|>",
                                eos_token="<|im_end|>", clean_up_tokenization_spaces=False)
    P.ensure_action_tokens(t)
    return t


def cli_prompt(task, state, views, template, thinking, mode="joint", image_tokens=64):
    args = [BIN, "prompt", "--vlm", VLM, "--task", task, "--mode", mode, "--image-tokens", image_tokens,
            "--view-mask", ",".join("1" if v else "0" for v in views), "--template", FIX / "templates" / f"{template}.jinja"]
    if state:
        args += ["--state", ",".join(repr(float(s)) for s in state)]
    if thinking is not None:
        args += ["--enable-thinking", str(thinking).lower()]
    proc = subprocess.run(list(map(str, args)), capture_output=True, text=True)
    assert proc.returncode == 0, proc.stderr
    return json.loads(proc.stdout)


@pytest.mark.parametrize("template", ["qwen3_5_2b", "qwen3_5_35b_a3b", "qwen3_vl_instruct"])
def test_prompts_match_transformers(tok, template):
    rng = random.Random(template)
    source = (FIX / "templates" / f"{template}.jinja").read_text()
    for i in range(8):
        task = TASKS[i % len(TASKS)]
        views = [rng.random() < 0.6 for _ in range(3)]
        state = [float(np.float32(rng.choice([rng.gauss(0, 1.5), 3.0, -3.0, -4.2, 9.9, -1e-30]))) for _ in range(rng.randint(0, 20))]
        thinking = [None, True, False][i % 3]
        mode = ["joint", "end_effector"][i % 2]
        got = cli_prompt(task, state, views, template, thinking, mode, image_tokens=[64, 3][i % 2])
        want = P.eval_prompt(tok, source, task, state, views, mode, None, thinking, [64, 3][i % 2])
        assert got["text"] == want["text"]
        assert got["input_ids"] == want["input_ids"]
        assert got["attention_mask"] == want["attention_mask"]
        assert got["state_bins"] == state_bins(state)


def test_default_template_and_thinking_of_the_vlm_dir(tok):
    """With nothing passed, the directory's chat_template.jinja (Qwen3.5 small) closes the think block."""
    proc = subprocess.run([BIN, "prompt", "--vlm", str(VLM), "--task", "pick", "--state", "0.5,-0.5"],
                          capture_output=True, text=True)
    assert proc.returncode == 0, proc.stderr
    got = json.loads(proc.stdout)
    assert got["text"].endswith("<|im_start|>assistant\n<think>\n\n</think>\n\n")
    want = P.eval_prompt(tok, (VLM / "chat_template.jinja").read_text(), "pick", [0.5, -0.5], (True, False, False))
    assert got["input_ids"] == want["input_ids"]
    assert got["action_token_base"] == tok.convert_tokens_to_ids("<robot_action_0>")


def test_bad_prompt_inputs(tmp_path):
    proc = subprocess.run([BIN, "prompt", "--vlm", str(VLM), "--task", "t", "--state", "0.1,nan"],
                          capture_output=True, text=True)
    assert proc.returncode != 0 and "state[1]" in proc.stderr
    proc = subprocess.run([BIN, "prompt", "--vlm", str(tmp_path), "--task", "t"], capture_output=True, text=True)
    assert proc.returncode != 0 and "tokenizer.json" in proc.stderr
