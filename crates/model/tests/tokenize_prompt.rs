//! Prompts, training layouts, state bins and the action vocabulary against the committed vectors
//! (transformers `apply_chat_template` + tokenization on the same template files and messages).

use std::path::{Path, PathBuf};

use internvla_model::tokenize::prompt::{A15Prompt, PromptBuilder, TrainTargets};
use internvla_model::tokenize::state::{format_state, state_bins, MAX_STATE_DIM};
use internvla_model::tokenize::template::{ChatTemplate, Message, RenderOptions, Role};
use internvla_model::tokenize::{
    action_token, TextTokenizer, TokenizeError, NUM_ACTION_TOKENS, QWEN35_BASE_VOCAB_LEN,
};
use serde_json::Value;

fn fixtures() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../../tests/fixtures/tokenize")
}

fn vectors() -> Value {
    let text =
        std::fs::read_to_string(fixtures().join("prompt_vectors.json")).expect("prompt vectors");
    serde_json::from_str(&text).expect("parse")
}

fn builder(template: &str, enable_thinking: Option<bool>, image_tokens: usize) -> PromptBuilder {
    let template = ChatTemplate::from_file(fixtures().join(format!("templates/{template}.jinja")))
        .expect("template");
    PromptBuilder::from_dir(fixtures().join("qwen_tiny"))
        .expect("qwen_tiny")
        .with_template(template)
        .with_enable_thinking(enable_thinking)
        .with_image_tokens(image_tokens)
}

fn prompt_of(case: &Value) -> A15Prompt {
    let state: Vec<f32> = case["state"]
        .as_array()
        .unwrap()
        .iter()
        .map(|v| v.as_f64().unwrap() as f32)
        .collect();
    let views: Vec<bool> = case["views"]
        .as_array()
        .unwrap()
        .iter()
        .map(|v| v.as_bool().unwrap())
        .collect();
    let mut prompt = A15Prompt::new(case["task"].as_str().unwrap(), state)
        .with_mode(case["mode"].as_str().unwrap())
        .with_view_mask(views);
    if let Some(memory) = case["language_memory"].as_str() {
        prompt = prompt.with_language_memory(memory);
    }
    prompt
}

fn u32s(v: &Value) -> Vec<u32> {
    v.as_array()
        .unwrap()
        .iter()
        .map(|x| x.as_u64().unwrap() as u32)
        .collect()
}

fn u8s(v: &Value) -> Vec<u8> {
    v.as_array()
        .unwrap()
        .iter()
        .map(|x| x.as_u64().unwrap() as u8)
        .collect()
}

#[test]
fn eval_prompts_match_transformers() {
    let v = vectors();
    let mut n = 0;
    for case in v["cases"]
        .as_array()
        .unwrap()
        .iter()
        .filter(|c| c["kind"] == "eval")
    {
        let thinking = case["enable_thinking"].as_bool();
        let b = builder(
            case["template"].as_str().unwrap(),
            thinking,
            case["image_tokens"].as_u64().unwrap() as usize,
        );
        let prompt = prompt_of(case);
        let bins = state_bins(&prompt.state, MAX_STATE_DIM).unwrap();
        let want_bins: Vec<i32> = case["state_bins"]
            .as_array()
            .unwrap()
            .iter()
            .map(|x| x.as_i64().unwrap() as i32)
            .collect();
        assert_eq!(bins, want_bins, "state bins of {:?}", prompt.state);
        let got = b.eval(&prompt).unwrap();
        let want = &case["expected"];
        let label = format!(
            "{} thinking={thinking:?} task={:?} views={:?}",
            case["template"], prompt.task, prompt.views
        );
        assert_eq!(
            got.text,
            want["text"].as_str().unwrap(),
            "rendered text, {label}"
        );
        assert_eq!(got.input_ids, u32s(&want["input_ids"]), "ids, {label}");
        assert_eq!(
            got.attention_mask,
            u8s(&want["attention_mask"]),
            "attention mask, {label}"
        );
        n += 1;
    }
    assert!(n >= 30, "{n} eval cases");
}

#[test]
fn training_layouts_match_the_reference() {
    let v = vectors();
    let mut modes = std::collections::BTreeSet::new();
    for case in v["cases"]
        .as_array()
        .unwrap()
        .iter()
        .filter(|c| c["kind"] == "train")
    {
        let b = builder(
            case["template"].as_str().unwrap(),
            case["enable_thinking"].as_bool(),
            case["image_tokens"].as_u64().unwrap() as usize,
        );
        let targets = TrainTargets {
            subtask: case["subtask"].as_str().map(str::to_owned),
            fast_ids: case["fast_ids"]
                .as_array()
                .map(|a| a.iter().map(|x| x.as_u64().unwrap() as u32).collect())
                .unwrap_or_default(),
        };
        let got = b
            .train(
                &prompt_of(case),
                &targets,
                case["max_length"].as_u64().unwrap() as usize,
            )
            .unwrap();
        let want = &case["expected"];
        let label = format!(
            "{} subtask={:?} fast={}",
            case["template"],
            targets.subtask,
            targets.fast_ids.len()
        );
        assert_eq!(got.text, want["text"].as_str().unwrap(), "text, {label}");
        assert_eq!(got.input_ids, u32s(&want["input_ids"]), "ids, {label}");
        assert_eq!(
            got.attention_mask,
            u8s(&want["attention_mask"]),
            "attention, {label}"
        );
        let labels: Vec<i64> = want["labels"]
            .as_array()
            .unwrap()
            .iter()
            .map(|x| x.as_i64().unwrap())
            .collect();
        assert_eq!(got.labels, labels, "labels, {label}");
        let fast_mask: Vec<bool> = want["fast_token_mask"]
            .as_array()
            .unwrap()
            .iter()
            .map(|x| x.as_bool().unwrap())
            .collect();
        assert_eq!(got.fast_token_mask, fast_mask, "fast mask, {label}");
        assert_eq!(
            got.label_mode as i64,
            want["label_mode"].as_i64().unwrap(),
            "label mode, {label}"
        );
        modes.insert(got.label_mode as i64);
    }
    assert_eq!(modes.len(), 4, "all four label modes are covered");
}

#[test]
fn qwen35_small_template_closes_the_think_block_by_default() {
    let prompt = A15Prompt::new("pick", vec![0.0]).with_views(1);
    let closed = builder("qwen3_5_2b", None, 64).eval(&prompt).unwrap();
    assert!(
        closed
            .text
            .ends_with("<|im_start|>assistant\n<think>\n\n</think>\n\n"),
        "{}",
        closed.text
    );
    let open = builder("qwen3_5_2b", Some(true), 64).eval(&prompt).unwrap();
    assert!(open.text.ends_with("<|im_start|>assistant\n<think>\n"));
    let large = builder("qwen3_5_35b_a3b", None, 64).eval(&prompt).unwrap();
    assert!(
        large.text.ends_with("<|im_start|>assistant\n<think>\n"),
        "large models think by default"
    );
    let vl = builder("qwen3_vl_instruct", None, 64)
        .eval(&prompt)
        .unwrap();
    assert!(vl.text.ends_with("<|im_start|>assistant\n"));
    // The whole A1.5 eval prompt, written out (official_model.md §5), with 64 pads per view.
    let want = concat!(
        "<|im_start|>system\nYou are a helpful physical assistant.<|im_end|>\n<|im_start|>user\n",
        "<|vision_start|><|image_pad|><|vision_end|>Task: pick; Control Mode: <joint>; State: ",
    );
    assert!(closed.text.starts_with(want), "{}", closed.text);
    let b = builder("qwen3_5_2b", None, 64);
    let pad = b.image_pad_id();
    assert_eq!(closed.input_ids.iter().filter(|t| **t == pad).count(), 64);
}

#[test]
fn action_tokens_follow_the_base_length() {
    let v = vectors();
    let base = v["base_len"].as_u64().unwrap() as u32;
    let mut tok = TextTokenizer::from_dir(fixtures().join("qwen_tiny")).unwrap();
    assert_eq!(
        tok.len() as u32,
        base,
        "base length = len(tokenizer) before the extension"
    );
    assert!(tok.action_vocab().is_none());
    let vocab = tok.add_action_tokens().unwrap();
    assert_eq!(vocab.base_len, base);
    assert_eq!(tok.len() as u32, base + NUM_ACTION_TOKENS);
    for k in [0, 1, 7, 1000, 2047] {
        assert_eq!(tok.token_id(&action_token(k)).unwrap(), base + k);
        assert_eq!(vocab.text_id(k).unwrap(), base + k);
        assert_eq!(vocab.fast_id(base + k), Some(k));
        assert_eq!(tok.encode(&action_token(k)).unwrap(), vec![base + k]);
        assert_eq!(tok.decode(&[base + k], false).unwrap(), action_token(k));
    }
    assert_eq!(vocab.fast_id(base - 1), None);
    assert_eq!(vocab.fast_id(base + NUM_ACTION_TOKENS), None);
    assert!(vocab.text_id(NUM_ACTION_TOKENS).is_err());
    // Adding again is a no-op.
    assert_eq!(tok.add_action_tokens().unwrap(), vocab);
    // The real Qwen3.5 numbers: 248077..=250124, and the 250368-row official embedding is enough.
    let real = internvla_model::tokenize::ActionVocab {
        base_len: QWEN35_BASE_VOCAB_LEN,
        count: NUM_ACTION_TOKENS,
    };
    assert_eq!(real.last_id(), 250_124);
    assert!(real.check_embedding_rows(250_368).is_ok());
    assert!(matches!(
        real.check_embedding_rows(248_320),
        Err(TokenizeError::EmbeddingRows {
            rows: 248_320,
            needed: 250_125
        })
    ));
}

#[test]
fn saved_tokenizer_with_action_tokens_is_recognized() {
    let dir = scratch("saved_with_actions");
    let mut tok = TextTokenizer::from_dir(fixtures().join("qwen_tiny")).unwrap();
    let vocab = tok.add_action_tokens().unwrap();
    tok.inner().save(dir.join("tokenizer.json"), false).unwrap();
    let back = TextTokenizer::from_file(dir.join("tokenizer.json")).unwrap();
    assert_eq!(back.action_vocab(), Some(vocab));
    // A partial set (here only <robot_action_5>) is refused, as the official code refuses it.
    let mut json: Value = serde_json::from_str(
        &std::fs::read_to_string(fixtures().join("qwen_tiny/tokenizer.json")).unwrap(),
    )
    .unwrap();
    let next = json["added_tokens"]
        .as_array()
        .unwrap()
        .iter()
        .map(|t| t["id"].as_u64().unwrap())
        .max()
        .unwrap()
        + 1;
    json["added_tokens"]
        .as_array_mut()
        .unwrap()
        .push(serde_json::json!({
            "id": next, "content": "<robot_action_5>", "single_word": false, "lstrip": false,
            "rstrip": false, "normalized": false, "special": true
        }));
    std::fs::write(dir.join("partial.json"), json.to_string()).unwrap();
    assert!(matches!(
        TextTokenizer::from_file(dir.join("partial.json")),
        Err(TokenizeError::ActionTokens(_))
    ));
}

#[test]
fn state_text_of_the_spec() {
    // fast_state_flow.md §2.4 example (values given as u, so s = 3u).
    let bins = state_bins(&[0.0, 1.5, -0.75, 3.0, -3.6], 5).unwrap();
    assert_eq!(format_state(&bins), "128 192 96 255 -1");
}

// ------------------------------------------------------------------------------- bad input

#[test]
fn bad_prompt_inputs_are_errors() {
    let b = builder("qwen3_5_2b", None, 64);
    let nan = A15Prompt::new("pick", vec![0.0, f32::NAN]);
    assert!(matches!(
        b.eval(&nan),
        Err(TokenizeError::NonFinite {
            what: "state",
            index: 1,
            ..
        })
    ));
    let inf = A15Prompt::new("pick", vec![f32::INFINITY]);
    assert!(matches!(b.eval(&inf), Err(TokenizeError::NonFinite { .. })));
    // An image pad typed into the task would get image features the processor cannot provide.
    let injected = A15Prompt::new("look <|image_pad|> here", vec![0.0]).with_views(1);
    assert!(matches!(b.eval(&injected), Err(TokenizeError::Invalid(_))));
    // An absurd image token count is refused before allocating.
    let huge = builder("qwen3_5_2b", None, 1 << 40);
    assert!(matches!(
        huge.eval(&A15Prompt::new("pick", vec![0.0]).with_views(1)),
        Err(TokenizeError::Invalid(_))
    ));
    // FAST ids beyond the 2048 action tokens.
    let targets = TrainTargets {
        subtask: None,
        fast_ids: vec![3, NUM_ACTION_TOKENS],
    };
    assert!(b
        .train(&A15Prompt::new("pick", vec![0.0]), &targets, 650)
        .is_err());
}

#[test]
fn bad_template_inputs_are_errors() {
    // The template's own raise_exception reaches the caller with its message.
    let t = ChatTemplate::from_file(fixtures().join("templates/qwen3_5_2b.jinja")).unwrap();
    let err = t.render(&[], RenderOptions::default()).unwrap_err();
    assert!(err.to_string().contains("No messages provided."), "{err}");
    let err = t
        .render(
            &[Message::text(Role::System, "s")],
            RenderOptions::default(),
        )
        .unwrap_err();
    assert!(
        err.to_string().contains("No user query found in messages."),
        "{err}"
    );
    assert!(matches!(
        ChatTemplate::from_source("{% if %}"),
        Err(TokenizeError::Template(_))
    ));
    let dir = scratch("no_template");
    assert!(matches!(
        ChatTemplate::from_dir(&dir),
        Err(TokenizeError::NoChatTemplate { .. })
    ));
    // tokenizer_config.json may carry the template (older checkpoints), also as a named list.
    std::fs::write(
        dir.join("tokenizer_config.json"),
        r#"{"chat_template": [{"name": "default", "template": "{{ messages[0].content }}"}]}"#,
    )
    .unwrap();
    let t = ChatTemplate::from_dir(&dir).unwrap();
    assert_eq!(
        t.render(&[Message::text(Role::User, "hi")], RenderOptions::default())
            .unwrap(),
        "hi"
    );
    assert!(matches!(
        TextTokenizer::from_dir(&dir),
        Err(TokenizeError::Io { .. })
    ));
    std::fs::write(dir.join("tokenizer.json"), "{not json").unwrap();
    assert!(matches!(
        TextTokenizer::from_dir(&dir),
        Err(TokenizeError::Tokenizer { .. })
    ));
}

fn scratch(name: &str) -> PathBuf {
    let dir = Path::new(env!("CARGO_TARGET_TMPDIR"))
        .join("tokenize")
        .join(name);
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).unwrap();
    dir
}

#[test]
fn state_is_padded_to_the_configured_width_not_to_32() {
    // A config with max_state_dim 2 (a 2-joint arm) bins exactly its two values, as the official
    // processor does with the config's width; 32 is only the default.
    let state = vec![0.3_f32, -0.6];
    let narrow = A15Prompt::new("reach", state.clone()).with_max_state_dim(2);
    let text = narrow.user_text(None).expect("user text");
    let expected = format!("State: {}", format_state(&state_bins(&state, 2).unwrap()));
    assert!(text.ends_with(&expected), "{text}");
    assert_eq!(state_bins(&state, 2).unwrap().len(), 2);
    let default = A15Prompt::new("reach", state.clone())
        .user_text(None)
        .unwrap();
    assert!(default.ends_with(&format!(
        "State: {}",
        format_state(&state_bins(&state, MAX_STATE_DIM).unwrap())
    )));
}
