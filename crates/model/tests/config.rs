//! Config parsing as transformers reads `config.json`: rope keys in all their spellings, derived
//! layer types, unknown keys tolerated, inconsistent values refused with the field's name.

use internvla_model::config::{LayerType, Qwen35Config};

fn text(extra: &str) -> String {
    format!(
        r#"{{"model_type": "qwen3_5_text", "vocab_size": 64, "hidden_size": 16, "intermediate_size": 32,
        "num_hidden_layers": 8, "num_attention_heads": 4, "num_key_value_heads": 2, "head_dim": 8,
        "linear_num_key_heads": 2, "linear_num_value_heads": 4, "linear_key_head_dim": 4, "linear_value_head_dim": 6,
        "attn_output_gate": true, "mtp_num_hidden_layers": 1, "some_future_key": [1, 2] {extra}}}"#
    )
}

/// A text config whose rope fits head_dim 8.
fn text_ok(extra: &str) -> String {
    text(&format!(
        r#", "rope_parameters": {{"partial_rotary_factor": 0.5, "mrope_section": [1, 1, 0]}} {extra}"#
    ))
}

#[test]
fn layer_types_derive_from_the_interval() {
    let c = Qwen35Config::from_json(&text_ok(""), "t")
        .unwrap()
        .text("t")
        .unwrap();
    use LayerType::{FullAttention as F, LinearAttention as L};
    assert_eq!(c.layer_types, vec![L, L, L, F, L, L, L, F]);
    let c = Qwen35Config::from_json(&text_ok(r#", "full_attention_interval": 2"#), "t")
        .unwrap()
        .text("t")
        .unwrap();
    assert_eq!(c.layer_types, vec![L, F, L, F, L, F, L, F]);
    let err = Qwen35Config::from_json(&text_ok(r#", "layer_types": ["linear_attention"]"#), "t")
        .unwrap()
        .text("t")
        .unwrap_err()
        .to_string();
    assert!(
        err.contains("layer_types has 1 entries but num_hidden_layers is 8"),
        "{err}"
    );
}

#[test]
fn rope_defaults_legacy_keys_and_priority() {
    // Defaults: theta 10000, partial 0.25 → rotary 2 of head_dim 8, mrope [11, 11, 10] does not fit.
    let err = Qwen35Config::from_json(&text(""), "t")
        .unwrap()
        .text("t")
        .unwrap_err()
        .to_string();
    assert!(
        err.contains("mrope_section [11, 11, 10] sums to 32, expected rotary_dim/2 = 1"),
        "{err}"
    );
    // Legacy top-level keys.
    let c = Qwen35Config::from_json(&text(r#", "rope_theta": 500000.0, "partial_rotary_factor": 0.5, "rope_scaling": {"mrope_section": [1, 1, 0]}"#), "t")
        .unwrap()
        .text("t")
        .unwrap();
    assert_eq!(
        (c.rope_theta, c.rotary_dim, c.mrope_section),
        (500000.0, 4, [1, 1, 0])
    );
    // rope_parameters wins over the legacy keys.
    let c = Qwen35Config::from_json(
        &text(r#", "rope_theta": 5.0, "rope_parameters": {"rope_type": "default", "rope_theta": 1e7, "partial_rotary_factor": 1.0, "mrope_section": [2, 1, 1]}"#),
        "t",
    )
    .unwrap()
    .text("t")
    .unwrap();
    assert_eq!(
        (c.rope_theta, c.rotary_dim, c.mrope_section),
        (1e7, 8, [2, 1, 1])
    );
    let err = Qwen35Config::from_json(
        &text(r#", "rope_parameters": {"rope_type": "yarn", "mrope_section": [1, 0, 0]}"#),
        "t",
    )
    .unwrap()
    .text("t")
    .unwrap_err()
    .to_string();
    assert!(err.contains("rope_type \"yarn\" is not supported"), "{err}");
}

#[test]
fn nested_vlm_config_and_tie_flag() {
    let vlm = format!(
        r#"{{"model_type": "qwen3_5", "tie_word_embeddings": true, "image_token_id": 7, "text_config": {}, "vision_config": {{"depth": 2, "hidden_size": 8, "num_heads": 2, "out_hidden_size": 16}}}}"#,
        text(r#", "rope_parameters": {"partial_rotary_factor": 0.5, "mrope_section": [1, 1, 0]}"#)
    );
    let c = Qwen35Config::from_json(&vlm, "vlm").unwrap();
    assert!(c.tied_embeddings());
    assert_eq!(c.image_token_id, 7);
    assert_eq!(c.vision_config.as_ref().unwrap().depth, 2);
    assert!(c.text("vlm").unwrap().tie_word_embeddings);
    let err = Qwen35Config::from_json(r#"{"model_type": "llama", "text_config": {}}"#, "x")
        .unwrap_err()
        .to_string();
    assert!(err.contains("missing field `vocab_size`"), "{err}");
    let err = Qwen35Config::from_json(&text("").replace("qwen3_5_text", "llama"), "x")
        .unwrap_err()
        .to_string();
    assert!(err.contains("model_type is \"llama\""), "{err}");
}

#[test]
fn head_counts_must_divide() {
    let err = Qwen35Config::from_json(
        &text_ok("").replace("\"num_key_value_heads\": 2", "\"num_key_value_heads\": 3"),
        "t",
    )
    .unwrap()
    .text("t")
    .unwrap_err()
    .to_string();
    assert!(
        err.contains("num_attention_heads (4) must be a multiple of num_key_value_heads (3)"),
        "{err}"
    );
    let err = Qwen35Config::from_json(
        &text_ok("").replace("\"head_dim\": 8", "\"head_dim\": 0"),
        "t",
    )
    .unwrap()
    .text("t")
    .unwrap_err()
    .to_string();
    assert!(err.contains("head_dim must be positive"), "{err}");
}
