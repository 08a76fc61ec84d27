//! A faster path through exactly the byte-level BPE that `tokenizers` runs for a FAST tokenizer.
//!
//! The `tokenizers` pipeline (NormalizedString alignments, the pre-tokenizer's per-byte
//! transforms, `Encoding`, a `String` per token) costs ~10× the BPE work itself on a 1600-char
//! FAST string. For the one configuration FAST tokenizers use — no normalizer, no added tokens,
//! ByteLevel pre-tokenizer with the GPT-2 regex, plain BPE (no dropout, unk, prefixes, byte
//! fallback or ignore_merges), ByteLevel decoder — this module computes the same ids:
//!
//! 1. Split like `ByteLevel::pre_tokenize`: the same regex pattern on the same engine (onig via
//!    `tokenizers::utils::SysRegex`). When every char lies in U+00C0..=U+024F except × and ÷ (all
//!    `\p{L}`, checked in a test), the regex yields the whole string as one ` ?\p{L}+` piece, which is
//!    taken without running it (the common case: coefficients -162..=237 with min_token -354).
//! 2. Each piece's UTF-8 bytes become the vocab ids of their GPT-2 byte chars (bytes whose char is
//!    not in the vocab are dropped, as BPE without unk does).
//! 3. Merges in the order of `Word::merge_all`: lowest rank first, then leftmost. Because a merge
//!    that uses token z always ranks after the merge that made z (checked at load; otherwise this
//!    path is not used), ranks come out non-decreasing, so a bucket queue per rank replays the
//!    heap's order exactly: over runs of equal symbols (`runs.rs`, the path taken), and symbol by
//!    symbol with each bucket sorted by position (`merge_symbols`, the tests' reference).
//!
//! Decoding maps ids to the bytes the ByteLevel decoder produces and applies `from_utf8_lossy`.
//! Tests compare both directions with the `tokenizers` pipeline on every test chunk.

use super::runs::{Merges, RunScratch};
use serde_json::Value;
use tokenizers::utils::SysRegex;
use tokenizers::Tokenizer;

/// `ByteLevel`'s split pattern (pre_tokenizers/byte_level.rs of tokenizers 0.22).
const BYTE_LEVEL_PATTERN: &str =
    r"'s|'t|'re|'ve|'m|'ll|'d| ?\p{L}+| ?\p{N}+| ?[^\s\p{L}\p{N}]+|\s+(?!\S)|\s+";

pub(super) const NONE: u32 = u32::MAX;

/// Token pair → merge rank: open addressing, one u64 per slot (`left:16 | right:16 | rank:32`), so
/// a FAST table (8192 slots, load ≤ 1/4) is 64 KiB. Vocabularies past 65536 ids are not taken
/// by the fast path.
pub(super) struct PairMap {
    slots: Vec<u64>,
    /// Rank of (a, a) per token a, or NONE: looked up for every run, so a plain array read.
    self_ranks: Vec<u32>,
    mask: usize,
    shift: u32,
}

impl PairMap {
    fn new(pairs: &[(u32, u32)], size: usize) -> Self {
        let capacity = (pairs.len() * 4).next_power_of_two().max(16);
        let shift = 64 - capacity.trailing_zeros();
        let mut map = Self {
            slots: vec![u64::MAX; capacity],
            self_ranks: vec![NONE; size],
            mask: capacity - 1,
            shift,
        };
        for (rank, (a, b)) in pairs.iter().enumerate() {
            let key = (a << 16) | b;
            let mut slot = map.hash(key);
            while map.slots[slot] != u64::MAX && (map.slots[slot] >> 32) as u32 != key {
                slot = (slot + 1) & map.mask;
            }
            // A repeated pair keeps its last rank, as the `tokenizers` merge map does.
            map.slots[slot] = (u64::from(key) << 32) | rank as u64;
            if a == b {
                map.self_ranks[*a as usize] = rank as u32;
            }
        }
        map
    }

    /// Fibonacci hashing: the top bits of key × 2^64/φ.
    #[inline]
    fn hash(&self, key: u32) -> usize {
        (u64::from(key).wrapping_mul(0x9E37_79B9_7F4A_7C15) >> self.shift) as usize
    }

    #[inline]
    pub(super) fn rank(&self, a: u32, b: u32) -> u32 {
        let key = (a << 16) | b;
        let mut slot = self.hash(key);
        loop {
            let entry = self.slots[slot];
            if entry == u64::MAX {
                return NONE;
            }
            if (entry >> 32) as u32 == key {
                return entry as u32;
            }
            slot = (slot + 1) & self.mask;
        }
    }

    /// Rank of the pair (a, a), or NONE.
    #[inline]
    pub(super) fn self_rank(&self, a: u32) -> u32 {
        self.self_ranks.get(a as usize).copied().unwrap_or(NONE)
    }

    /// (left, right, effective rank) of every distinct pair.
    fn entries(&self) -> impl Iterator<Item = (u32, u32, u32)> + '_ {
        self.slots
            .iter()
            .filter(|e| **e != u64::MAX)
            .map(|e| ((e >> 48) as u32, ((e >> 32) & 0xFFFF) as u32, *e as u32))
    }
}

/// The byte-level BPE of a FAST tokenizer, in plain arrays.
pub(super) struct FastBpe {
    regex: SysRegex,
    add_prefix_space: bool,
    /// Vocab id of the GPT-2 char of each byte, or NONE.
    byte_ids: [u32; 256],
    /// Merge rank → (left, right, new id).
    merges: Vec<(u32, u32, u32)>,
    pairs: PairMap,
    /// Bytes each id decodes to (ByteLevel decoder), indexed by id; None for unused ids.
    pieces: Vec<Option<Vec<u8>>>,
    /// For a two-byte char (U+0080..U+07FF, index cp - 0x80): the token its two bytes always merge
    /// into before either byte can merge with a neighbour, or NONE (see `two_byte_tokens`).
    two_byte: Vec<u32>,
    /// For each char of the shortcut range (index cp - 0xC0): the symbols `push_char` makes of it
    /// (NONE where fewer), or None for the two non-letters × and ÷.
    letter_symbols: Vec<Option<[u32; 2]>>,
    /// The chars each id decodes to on its own, as (start, len) in `id_chars`, or len NONE when its
    /// bytes are not whole UTF-8 chars (or the id is unused).
    id_char_spans: Vec<(u32, u32)>,
    id_chars: Vec<u32>,
}

/// Per-call scratch space, reused across calls.
#[derive(Default)]
pub(super) struct Scratch {
    ids: Vec<u32>,
    runs: RunScratch,
    /// The symbol-by-symbol merge's lists (tests only).
    #[cfg(test)]
    symbols: SymbolScratch,
}

#[cfg(test)]
#[derive(Default)]
struct SymbolScratch {
    prev: Vec<u32>,
    next: Vec<u32>,
    head: Vec<u32>,
    entry_pos: Vec<u32>,
    entry_next: Vec<u32>,
    bucket: Vec<u32>,
}

impl FastBpe {
    /// The fast path for `bpe`, or `None` when its configuration is not the plain FAST one.
    pub(super) fn new(bpe: &Tokenizer) -> Option<Self> {
        let json: Value = serde_json::from_str(&bpe.to_string(false).ok()?).ok()?;
        let null_or = |v: &Value, f: fn(&Value) -> bool| v.is_null() || f(v);
        if !json["normalizer"].is_null()
            || !json["added_tokens"].as_array().is_none_or(|a| a.is_empty())
        {
            return None;
        }
        let pre = &json["pre_tokenizer"];
        if pre["type"] != "ByteLevel" || pre["use_regex"] != true {
            return None;
        }
        let add_prefix_space = pre["add_prefix_space"].as_bool()?;
        if !null_or(&json["post_processor"], |p| p["type"] == "ByteLevel")
            || json["decoder"]["type"] != "ByteLevel"
        {
            return None;
        }
        let model = &json["model"];
        let plain = model["type"] == "BPE"
            && null_or(&model["dropout"], |d| d.as_f64() == Some(0.0))
            && model["unk_token"].is_null()
            && model["continuing_subword_prefix"].is_null()
            && model["end_of_word_suffix"].is_null()
            && model["byte_fallback"] != true
            && model["ignore_merges"] != true;
        if !plain {
            return None;
        }
        let vocab = model["vocab"].as_object()?;
        let size = vocab.values().filter_map(Value::as_u64).max()? as usize + 1;
        if size > 1 << 16 {
            return None; // ids must fit the 16-bit halves of the pair map keys
        }
        let mut pieces: Vec<Option<Vec<u8>>> = vec![None; size];
        let table = super::byte_to_char_table();
        let mut byte_ids = [NONE; 256];
        for (token, id) in vocab {
            let id = id.as_u64()? as usize;
            let mut bytes = Vec::new();
            super::byte_level_bytes(token, &mut bytes);
            pieces[id] = Some(bytes);
            let mut chars = token.chars();
            if let (Some(c), None) = (chars.next(), chars.next()) {
                if let Some(b) = table.iter().position(|t| *t == c) {
                    byte_ids[b] = id as u32;
                }
            }
        }
        let mut merges = Vec::new();
        for merge in model["merges"].as_array()? {
            let (a, b) = match merge {
                Value::Array(parts) if parts.len() == 2 => {
                    (parts[0].as_str()?.to_owned(), parts[1].as_str()?.to_owned())
                }
                Value::String(text) => {
                    let (a, b) = text.split_once(' ')?;
                    (a.to_owned(), b.to_owned())
                }
                _ => return None,
            };
            let new = vocab.get(&format!("{a}{b}"))?.as_u64()? as u32;
            merges.push((
                vocab.get(&a)?.as_u64()? as u32,
                vocab.get(&b)?.as_u64()? as u32,
                new,
            ));
        }
        // Ranks must be monotone along merge chains for the bucket queue to equal the heap.
        let mut made_at = vec![NONE; size];
        for (rank, (_, _, new)) in merges.iter().enumerate() {
            made_at[*new as usize] = rank as u32; // the last merge that makes the token
        }
        for (rank, (a, b, _)) in merges.iter().enumerate() {
            for part in [a, b] {
                let made = made_at[*part as usize];
                if made != NONE && made >= rank as u32 {
                    return None;
                }
            }
        }
        let pair_list: Vec<(u32, u32)> = merges.iter().map(|(a, b, _)| (*a, *b)).collect();
        let pairs = PairMap::new(&pair_list, size);
        let two_byte = two_byte_tokens(&pairs, &merges, &byte_ids, size);
        let (mut id_char_spans, mut id_chars) = (Vec::with_capacity(size), Vec::new());
        for piece in &pieces {
            match piece.as_deref().map(std::str::from_utf8) {
                Some(Ok(text)) => {
                    let start = id_chars.len() as u32;
                    id_chars.extend(text.chars().map(u32::from));
                    id_char_spans.push((start, id_chars.len() as u32 - start));
                }
                _ => id_char_spans.push((0, NONE)),
            }
        }
        let mut bpe = Self {
            regex: SysRegex::new(BYTE_LEVEL_PATTERN).ok()?,
            add_prefix_space,
            byte_ids,
            pairs,
            merges,
            pieces,
            two_byte,
            letter_symbols: Vec::new(),
            id_char_spans,
            id_chars,
        };
        let mut scratch = Scratch::default();
        bpe.letter_symbols = (0xC0..=0x24F)
            .map(|cp| {
                if !Self::is_shortcut_letter(cp) {
                    return None;
                }
                scratch.ids.clear();
                bpe.push_char(cp, &mut scratch);
                let mut symbols = [NONE; 2];
                for (slot, id) in symbols.iter_mut().zip(&scratch.ids) {
                    *slot = *id;
                }
                Some(symbols)
            })
            .collect();
        Some(bpe)
    }

    /// Ids of `text` (the FAST code point string).
    pub(super) fn encode(&self, text: &str, scratch: &mut Scratch, out: &mut Vec<u32>) {
        self.encode_with(text, scratch, out, Self::merge);
    }

    /// `encode` with `merge` merging each piece's symbols.
    fn encode_with(
        &self,
        text: &str,
        scratch: &mut Scratch,
        out: &mut Vec<u32>,
        merge: impl Fn(&Self, &mut Scratch, &mut Vec<u32>),
    ) {
        out.clear();
        let owned;
        let text = if self.add_prefix_space && !text.starts_with(' ') {
            owned = format!(" {text}");
            owned.as_str()
        } else {
            text
        };
        if text.is_empty() {
            return;
        }
        let mut piece = |piece: &str| {
            scratch.ids.clear();
            for c in piece.chars() {
                self.push_char(u32::from(c), scratch);
            }
            merge(self, scratch, out);
        };
        if text.chars().all(|c| Self::is_shortcut_letter(u32::from(c))) {
            piece(text);
            return;
        }
        let mut last = 0;
        for (start, end) in self.regex.find_iter(text) {
            if start > last {
                piece(&text[last..start]);
            }
            piece(&text[start..end]);
            last = end;
        }
        if last < text.len() {
            piece(&text[last..]);
        }
    }

    /// True when `cp` is in the range where a run of chars is one ` ?\p{L}+` regex piece.
    #[inline]
    pub(super) fn is_shortcut_letter(cp: u32) -> bool {
        (0xC0..=0x24F).contains(&cp) && cp != 0xD7 && cp != 0xF7
    }

    /// Ids of a quantized chunk (integral values) whose code points `q - min_token` all lie in the
    /// shortcut range, the common case: one regex piece (with the prefix space when configured),
    /// each coefficient mapped straight to its symbols, no string built. Returns false, with `out`
    /// empty, as soon as a coefficient falls outside the range (the caller then takes the general
    /// path, which also reports the errors).
    pub(super) fn encode_quantized_letters(
        &self,
        quantized: &[f64],
        min_token: f64,
        s: &mut Scratch,
        out: &mut Vec<u32>,
    ) -> bool {
        out.clear();
        s.ids.clear();
        if quantized.is_empty() {
            return true;
        }
        if self.add_prefix_space {
            self.push_byte(b' ', s);
        }
        for q in quantized {
            let v = q - min_token;
            // Also false for NaN; a negative v (clipped to 0 by FAST) is no letter either.
            if !(0xC0 as f64..=0x24F as f64).contains(&v) {
                return false;
            }
            let Some(symbols) = self.letter_symbols[(v as u32 - 0xC0) as usize] else {
                return false;
            };
            for id in symbols {
                if id != NONE {
                    s.ids.push(id);
                }
            }
        }
        self.merge(s, out);
        true
    }

    /// The coefficients (`char + min_token`) of ids that each decode to whole chars, read from the
    /// per-id tables; None when an id does not (unknown, or bytes split across ids), for the byte
    /// path. Their concatenation is then valid UTF-8 and these are its chars.
    pub(super) fn decode_coefficients(&self, ids: &[u32], min_token: i64) -> Option<Vec<i64>> {
        let mut out = Vec::with_capacity(ids.len() * 8);
        for id in ids {
            let (start, len) = *self.id_char_spans.get(*id as usize)?;
            if len == NONE {
                return None;
            }
            let chars = &self.id_chars[start as usize..(start + len) as usize];
            out.extend(chars.iter().map(|c| i64::from(*c) + min_token));
        }
        Some(out)
    }

    #[inline]
    fn push_byte(&self, b: u8, s: &mut Scratch) {
        let id = self.byte_ids[b as usize];
        if id != NONE {
            s.ids.push(id);
        }
    }

    #[inline]
    fn push_char(&self, cp: u32, s: &mut Scratch) {
        if (0x80..0x800).contains(&cp) && self.two_byte[(cp - 0x80) as usize] != NONE {
            s.ids.push(self.two_byte[(cp - 0x80) as usize]);
        } else if let Some(c) = char::from_u32(cp) {
            let mut utf8 = [0u8; 4];
            for b in c.encode_utf8(&mut utf8).bytes() {
                self.push_byte(b, s);
            }
        }
    }

    /// `Word::merge_all` on the symbols in `s.ids` (by runs, see `runs.rs`), appending the result
    /// to `out`.
    fn merge(&self, s: &mut Scratch, out: &mut Vec<u32>) {
        let merges = Merges {
            merges: &self.merges,
            pairs: &self.pairs,
        };
        merges.merge_runs(&s.ids, &mut s.runs, out);
    }

    /// Ids of `text` with every piece merged symbol by symbol (`merge_symbols`): the reference
    /// the run merge is tested against.
    #[cfg(test)]
    pub(super) fn encode_by_symbols(&self, text: &str, out: &mut Vec<u32>) {
        self.encode_with(text, &mut Scratch::default(), out, Self::merge_symbols);
    }

    /// `Word::merge_all` on the symbols in `s.ids`, one symbol at a time, appending the result to
    /// `out` (the tests' reference for `merge`).
    #[cfg(test)]
    fn merge_symbols(&self, s: &mut Scratch, out: &mut Vec<u32>) {
        let Scratch {
            ids, symbols: q, ..
        } = s;
        let n = ids.len();
        if n == 0 {
            return;
        }
        q.prev.clear();
        q.prev.extend((0..n as u32).map(|i| i.wrapping_sub(1)));
        q.next.clear();
        q.next
            .extend((1..=n as u32).map(|i| if i as usize == n { NONE } else { i }));
        q.head.clear();
        q.head.resize(self.merges.len(), NONE);
        q.entry_pos.clear();
        q.entry_next.clear();
        let mut lowest = NONE;
        let push = |q: &mut SymbolScratch, rank: u32, pos: u32, lowest: &mut u32| {
            q.entry_pos.push(pos);
            q.entry_next.push(q.head[rank as usize]);
            q.head[rank as usize] = (q.entry_pos.len() - 1) as u32;
            *lowest = (*lowest).min(rank);
        };
        for i in 0..n - 1 {
            let rank = self.pairs.rank(ids[i], ids[i + 1]);
            if rank != NONE {
                push(q, rank, i as u32, &mut lowest);
            }
        }
        let mut rank = lowest;
        while (rank as usize) < self.merges.len() {
            if q.head[rank as usize] == NONE {
                rank += 1;
                continue;
            }
            // Positions queued for this rank, leftmost first.
            q.bucket.clear();
            let mut e = q.head[rank as usize];
            while e != NONE {
                q.bucket.push(q.entry_pos[e as usize]);
                e = q.entry_next[e as usize];
            }
            q.head[rank as usize] = NONE;
            q.bucket.sort_unstable();
            let (left, right, new) = self.merges[rank as usize];
            for k in 0..q.bucket.len() {
                let pos = q.bucket[k] as usize;
                let next = q.next[pos];
                // A merged-away symbol has id NONE, so it never matches `left`.
                if next == NONE || ids[pos] != left || ids[next as usize] != right {
                    continue; // expired entry
                }
                // Merge pos with next.
                ids[pos] = new;
                ids[next as usize] = NONE;
                let after = q.next[next as usize];
                q.next[pos] = after;
                if after != NONE {
                    q.prev[after as usize] = pos as u32;
                }
                let before = q.prev[pos];
                if before != NONE {
                    let r = self.pairs.rank(ids[before as usize], new);
                    if r != NONE {
                        push(q, r, before, &mut lowest);
                    }
                }
                if after != NONE {
                    let r = self.pairs.rank(new, ids[after as usize]);
                    if r != NONE {
                        push(q, r, pos as u32, &mut lowest);
                    }
                }
            }
            rank += 1;
        }
        let mut i = 0u32;
        while i != NONE {
            out.push(ids[i as usize]);
            i = q.next[i as usize];
        }
    }

    /// The bytes the ByteLevel decoder makes of `ids` (unknown ids dropped), before the UTF-8
    /// check (invalid UTF-8 becomes U+FFFD when read as text).
    pub(super) fn decode_bytes(&self, ids: &[u32], bytes: &mut Vec<u8>) {
        bytes.clear();
        for id in ids {
            if let Some(Some(piece)) = self.pieces.get(*id as usize) {
                bytes.extend_from_slice(piece);
            }
        }
    }
}

/// Two-byte chars whose bytes x, y can be merged before the BPE starts: the merge (x, y) of rank r
/// happens in `merge_all` before anything else touches x or y when no merge has x on the right or y
/// on the left with a rank below r (x's only right neighbour is y and y's only left neighbour is x,
/// so nothing else can take them first). The result is then the same, with half the symbols.
fn two_byte_tokens(
    pairs: &PairMap,
    merges: &[(u32, u32, u32)],
    byte_ids: &[u32; 256],
    size: usize,
) -> Vec<u32> {
    let mut lowest_as_right = vec![NONE; size];
    let mut lowest_as_left = vec![NONE; size];
    for (left, right, rank) in pairs.entries() {
        lowest_as_left[left as usize] = lowest_as_left[left as usize].min(rank);
        lowest_as_right[right as usize] = lowest_as_right[right as usize].min(rank);
    }
    (0x80u32..0x800)
        .map(|cp| {
            let (x, y) = (
                byte_ids[(0xC0 | (cp >> 6)) as usize],
                byte_ids[(0x80 | (cp & 0x3F)) as usize],
            );
            if x == NONE || y == NONE {
                return NONE;
            }
            let rank = pairs.rank(x, y);
            let safe = rank != NONE
                && lowest_as_right[x as usize] > rank
                && lowest_as_left[y as usize] > rank;
            if safe {
                merges[rank as usize].2
            } else {
                NONE
            }
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    fn tokenizer(dir: &str) -> FastBpe {
        let path = std::path::Path::new(env!("CARGO_MANIFEST_DIR"))
            .join("../..")
            .join(dir)
            .join("tokenizer.json");
        FastBpe::new(&Tokenizer::from_file(&path).unwrap()).unwrap()
    }

    /// Strings like FAST's (runs of the zero char, near-zero chars, now and then any char of the
    /// shortcut range or a non-letter piece) merged by runs and symbol by symbol.
    #[test]
    fn merging_runs_equals_merging_symbols() {
        for dir in ["tests/fixtures/tokenize/fast_tiny", "examples/demo/fast"] {
            let fast = tokenizer(dir);
            let mut state = 0x9E37_79B9_7F4A_7C15u64;
            let mut below = move |n: u64| {
                state ^= state << 13;
                state ^= state >> 7;
                state ^= state << 17;
                state % n
            };
            let zero = 354u32; // chr(0 - min_token) with FAST's min_token -354
            let (mut scratch, mut ours, mut reference) =
                (Scratch::default(), Vec::new(), Vec::new());
            for case in 0..4000 {
                let len = 1 + below(if case % 10 == 0 { 3000 } else { 200 });
                let mut text = String::new();
                while (text.chars().count() as u64) < len {
                    let cp = match below(10) {
                        0..=3 => {
                            let longest = if below(2) == 0 { 6 } else { 200 };
                            let run = 1 + below(longest);
                            let c = zero + below(3) as u32 - 1;
                            text.extend(std::iter::repeat_n(
                                char::from_u32(c).unwrap(),
                                run as usize,
                            ));
                            continue;
                        }
                        4..=7 => zero + below(9) as u32 - 4,
                        8 => 0xC0 + below(0x250 - 0xC0) as u32,
                        _ => [0x20, 0x30, 0xD7, 0x41, 0x4E2D, 0x1F600][below(6) as usize],
                    };
                    if let Some(c) = char::from_u32(cp) {
                        text.push(c);
                    }
                }
                fast.encode(&text, &mut scratch, &mut ours);
                fast.encode_by_symbols(&text, &mut reference);
                assert_eq!(ours, reference, "{dir}: {text:?}");
            }
        }
    }

    #[test]
    fn the_shortcut_range_is_all_letters() {
        // Every char the shortcut accepts is matched by ` ?\p{L}+` on its own, so a string of them
        // is a single regex piece.
        let re = SysRegex::new(BYTE_LEVEL_PATTERN).unwrap();
        let text: String = ('\u{c0}'..='\u{24f}')
            .filter(|c| *c != '\u{d7}' && *c != '\u{f7}')
            .collect();
        let pieces: Vec<(usize, usize)> = re.find_iter(&text).collect();
        assert_eq!(pieces, vec![(0, text.len())]);
        for excluded in ['\u{d7}', '\u{f7}'] {
            let s = format!("a{excluded}b");
            assert_eq!(re.find_iter(&s).count(), 3, "{excluded:?} is not a letter");
        }
    }
}
