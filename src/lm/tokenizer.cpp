// Byte-level BPE tokenizer compatible with Hugging Face `tokenizers` (see tokenizer.h).
#include "bla_drone/lm/tokenizer.h"

#define PCRE2_CODE_UNIT_WIDTH 8
#include <pcre2.h>
#include <utf8proc.h>

#include <algorithm>
#include <cstdlib>
#include <fstream>
#include <mutex>
#include <nlohmann/json.hpp>
#include <queue>
#include <sstream>
#include <unordered_map>
#include <unordered_set>

#include "bla_drone/common/files.h"
#include "bla_drone/common/strings.h"

namespace bla::lm {

namespace {

using json = nlohmann::json;

// Ids index a vector (33 bytes per id), so they are bounded by the number of tokens the file
// lists plus a gap for unused ids: a file of 100 kB whose one id is 16 million must not make
// us allocate half a gigabyte. kMaxId caps it whatever the file's size.
constexpr int64_t kMaxId = 1 << 24;
constexpr int64_t kMaxIdGap = 1 << 16;
// Bounded like HF's cache so a long stream of unique words cannot grow memory forever.
constexpr std::size_t kCacheCapacity = 10000;

// ------------------------------------------------------------------ UTF-8 helpers

void append_utf8(std::string& out, uint32_t cp) {
  if (cp < 0x80) {
    out += static_cast<char>(cp);
  } else if (cp < 0x800) {
    out += static_cast<char>(0xC0 | (cp >> 6));
    out += static_cast<char>(0x80 | (cp & 0x3F));
  } else if (cp < 0x10000) {
    out += static_cast<char>(0xE0 | (cp >> 12));
    out += static_cast<char>(0x80 | ((cp >> 6) & 0x3F));
    out += static_cast<char>(0x80 | (cp & 0x3F));
  } else {
    out += static_cast<char>(0xF0 | (cp >> 18));
    out += static_cast<char>(0x80 | ((cp >> 12) & 0x3F));
    out += static_cast<char>(0x80 | ((cp >> 6) & 0x3F));
    out += static_cast<char>(0x80 | (cp & 0x3F));
  }
}

// Decodes one code point at s[i]. Returns the number of bytes of a valid sequence, or 0 and
// sets `bad` to the length of the maximal invalid subpart (>= 1). The maximal-subpart rule
// (Unicode ch. 3, "U+FFFD substitution") is what Rust's String::from_utf8_lossy uses, which
// is how HF turns decoded bytes into a string, so our U+FFFD count matches theirs.
std::size_t decode_utf8(std::string_view s, std::size_t i, uint32_t& cp, std::size_t& bad) {
  const auto b0 = static_cast<unsigned char>(s[i]);
  if (b0 < 0x80) {
    cp = b0;
    return 1;
  }
  std::size_t need;
  unsigned char lo = 0x80, hi = 0xBF;
  if (b0 >= 0xC2 && b0 <= 0xDF) {
    need = 1;
    cp = b0 & 0x1F;
  } else if (b0 >= 0xE0 && b0 <= 0xEF) {
    need = 2;
    cp = b0 & 0x0F;
    if (b0 == 0xE0) lo = 0xA0;  // overlong
    if (b0 == 0xED) hi = 0x9F;  // surrogates
  } else if (b0 >= 0xF0 && b0 <= 0xF4) {
    need = 3;
    cp = b0 & 0x07;
    if (b0 == 0xF0) lo = 0x90;  // overlong
    if (b0 == 0xF4) hi = 0x8F;  // above U+10FFFF
  } else {
    bad = 1;
    return 0;
  }
  for (std::size_t k = 1; k <= need; ++k) {
    if (i + k >= s.size()) {
      bad = k;
      return 0;
    }
    const auto b = static_cast<unsigned char>(s[i + k]);
    const unsigned char l = (k == 1) ? lo : 0x80, h = (k == 1) ? hi : 0xBF;
    if (b < l || b > h) {
      bad = k;
      return 0;
    }
    cp = (cp << 6) | (b & 0x3F);
  }
  return need + 1;
}

bool is_valid_utf8(std::string_view s) {
  for (std::size_t i = 0; i < s.size();) {
    uint32_t cp;
    std::size_t bad;
    const std::size_t n = decode_utf8(s, i, cp, bad);
    if (n == 0) return false;
    i += n;
  }
  return true;
}

std::string utf8_lossy(std::string_view s) {
  std::string out;
  out.reserve(s.size());
  for (std::size_t i = 0; i < s.size();) {
    uint32_t cp;
    std::size_t bad = 0;
    const std::size_t n = decode_utf8(s, i, cp, bad);
    if (n == 0) {
      out += "\xEF\xBF\xBD";
      i += bad;
    } else {
      out.append(s.substr(i, n));
      i += n;
    }
  }
  return out;
}

// ------------------------------------------------------------------ GPT-2 byte <-> unicode

// GPT-2's bytes_to_unicode: printable Latin-1 bytes map to themselves, the other 68 bytes to
// U+0100.. in byte order, so every byte becomes a visible, non-space character.
struct ByteMap {
  std::string byte_to_str[256];
  int16_t cp_to_byte[512];
  ByteMap() {
    std::fill(std::begin(cp_to_byte), std::end(cp_to_byte), int16_t{-1});
    uint32_t next = 256;
    for (int b = 0; b < 256; ++b) {
      const bool keep = (b >= 0x21 && b <= 0x7E) || (b >= 0xA1 && b <= 0xAC) || (b >= 0xAE && b <= 0xFF);
      const uint32_t cp = keep ? static_cast<uint32_t>(b) : next++;
      append_utf8(byte_to_str[b], cp);
      cp_to_byte[cp] = static_cast<int16_t>(b);
    }
  }
};

const ByteMap& byte_map() {
  static const ByteMap m;
  return m;
}

// ------------------------------------------------------------------ regex

struct Regex {
  pcre2_code* code = nullptr;
  bool jit = false;
  Regex() = default;
  Regex(const Regex&) = delete;
  Regex& operator=(const Regex&) = delete;
  ~Regex() { pcre2_code_free(code); }
};

std::unique_ptr<Regex> compile_regex(const std::string& pattern, bool literal, const std::string& where) {
  int err = 0;
  PCRE2_SIZE off = 0;
  uint32_t opts = PCRE2_UTF | PCRE2_UCP;
  if (literal) opts |= PCRE2_LITERAL;
  auto r = std::make_unique<Regex>();
  r->code = pcre2_compile(reinterpret_cast<PCRE2_SPTR>(pattern.data()), pattern.size(), opts, &err, &off, nullptr);
  if (!r->code) {
    PCRE2_UCHAR msg[256];
    pcre2_get_error_message(err, msg, sizeof msg);
    throw TokenizerError(where + ": bad regex at offset " + std::to_string(off) + ": " +
                         reinterpret_cast<const char*>(msg));
  }
  // JIT is several times faster; when the library lacks it the interpreter is still correct.
  r->jit = pcre2_jit_compile(r->code, PCRE2_JIT_COMPLETE) == 0;
  return r;
}

struct MatchData {
  pcre2_match_data* md;
  explicit MatchData(const pcre2_code* c) : md(pcre2_match_data_create_from_pattern(c, nullptr)) {
    if (!md) throw std::bad_alloc();
  }
  MatchData(const MatchData&) = delete;
  MatchData& operator=(const MatchData&) = delete;
  ~MatchData() { pcre2_match_data_free(md); }
};

// Splits `s` into regex matches and the gaps between them, all kept (HF's "Isolated"
// behaviour); empty pieces are dropped as HF drops them.
void split_isolated(const Regex& re, std::string_view s, std::vector<std::string_view>& out) {
  MatchData m(re.code);
  const auto* subj = reinterpret_cast<PCRE2_SPTR>(s.data());
  std::size_t pos = 0, gap_start = 0;
  while (pos <= s.size()) {
    // Input was validated (or made valid) before, so the per-call UTF check is skipped.
    int rc = pcre2_match(re.code, subj, s.size(), pos, PCRE2_NO_UTF_CHECK, m.md, nullptr);
    if (rc < 0 && rc != PCRE2_ERROR_NOMATCH && re.jit) {
      // The JIT stack (32 KiB by default) can run out on long inputs; the interpreter keeps
      // its backtracking state on the heap and gets much further.
      rc = pcre2_match(re.code, subj, s.size(), pos, PCRE2_NO_UTF_CHECK | PCRE2_NO_JIT, m.md, nullptr);
    }
    if (rc == PCRE2_ERROR_NOMATCH) break;
    if (rc < 0) {
      PCRE2_UCHAR msg[256];
      pcre2_get_error_message(rc, msg, sizeof msg);
      throw TokenizerError(std::string("encode: pre_tokenizer regex failed: ") + reinterpret_cast<const char*>(msg));
    }
    const PCRE2_SIZE* ov = pcre2_get_ovector_pointer(m.md);
    const std::size_t b = ov[0], e = ov[1];
    if (e == b) {
      // An empty match adds no piece; step over one whole code point to make progress.
      if (b >= s.size()) break;
      std::size_t n = 1;
      while (b + n < s.size() && (static_cast<unsigned char>(s[b + n]) & 0xC0) == 0x80) ++n;
      pos = b + n;
      continue;
    }
    if (b > gap_start) out.push_back(s.substr(gap_start, b - gap_start));
    out.push_back(s.substr(b, e - b));
    pos = gap_start = e;
  }
  if (gap_start < s.size()) out.push_back(s.substr(gap_start));
}

// GPT-2's pattern, used by ByteLevel when its use_regex flag is set.
const char* const kGpt2Pattern = R"('s|'t|'re|'ve|'m|'ll|'d| ?\p{L}+| ?\p{N}+| ?[^\s\p{L}\p{N}]+|\s+(?!\S)|\s+)";

// ------------------------------------------------------------------ added-token trie

struct Trie {
  struct Node {
    std::unordered_map<unsigned char, int32_t> next;
    int32_t added = -1;  // index into Impl::added, or -1
  };
  std::vector<Node> nodes{1};
  bool empty() const { return nodes.size() == 1; }
  void insert(std::string_view s, int32_t idx) {
    int32_t n = 0;
    for (unsigned char c : s) {
      auto it = nodes[n].next.find(c);
      if (it == nodes[n].next.end()) {
        nodes.emplace_back();
        const auto child = static_cast<int32_t>(nodes.size() - 1);
        nodes[n].next.emplace(c, child);
        n = child;
      } else {
        n = it->second;
      }
    }
    nodes[n].added = idx;
  }
};

}  // namespace

// ------------------------------------------------------------------ Impl

struct Tokenizer::Impl {
  struct Added {
    std::string content;
    int32_t id;
    bool special;
    bool normalized;
  };
  struct PreStep {
    std::unique_ptr<Regex> re;  // nullptr: ByteLevel without regex (no split)
  };

  std::string source;
  int64_t id_limit = kMaxId;  // ids lie in [0, id_limit), set by load()
  std::unordered_map<std::string, int32_t> vocab;
  std::vector<std::string> id_to_token;  // "" where no token has that id
  std::vector<char> id_present;
  std::unordered_map<uint64_t, std::pair<int32_t, int32_t>> merges;  // (a,b) -> (rank, new id)
  bool ignore_merges = false;
  bool nfc = false;
  std::vector<PreStep> pre_steps;
  std::vector<Added> added;
  std::unordered_map<std::string, int32_t> added_by_content;  // -> index into added
  std::unordered_map<int32_t, int32_t> added_by_id;            // -> index into added
  Trie raw_trie, norm_trie;  // tokens matched before / after normalization

  mutable std::mutex cache_mu;
  mutable std::unordered_map<std::string, std::vector<int32_t>> cache;

  static uint64_t pair_key(int32_t a, int32_t b) {
    return (static_cast<uint64_t>(static_cast<uint32_t>(a)) << 32) | static_cast<uint32_t>(b);
  }

  [[noreturn]] void fail(const std::string& field, const std::string& what) const {
    throw TokenizerError("tokenizer.json '" + source + "': " + field + ": " + what);
  }

  void set_id(int32_t id, const std::string& tok) {
    if (static_cast<std::size_t>(id) >= id_to_token.size()) {
      id_to_token.resize(static_cast<std::size_t>(id) + 1);
      id_present.resize(static_cast<std::size_t>(id) + 1, 0);
    }
    id_to_token[static_cast<std::size_t>(id)] = tok;
    id_present[static_cast<std::size_t>(id)] = 1;
  }

  void load(const json& j);
  void load_normalizer(const json& n);
  void load_pre_tokenizer(const json& p, const std::string& field);
  void load_model(const json& m);
  void load_added(const json& a);

  void split_added(std::string_view s, const Trie& trie, bool parse_special,
                   std::vector<std::pair<std::string_view, int32_t>>& out) const;
  void encode_normalized(std::string_view s, bool parse_special, std::vector<int32_t>& ids) const;
  void encode_word(std::string_view word, std::vector<int32_t>& ids) const;
  void bpe(const std::string& mapped, std::vector<int32_t>& ids) const;
};

void Tokenizer::Impl::load(const json& j) {
  if (!j.is_object()) fail("(top level)", "not a JSON object");
  if (!j.contains("model") || !j["model"].is_object()) fail("model", "missing or not an object");
  const json& m = j["model"];
  const std::size_t entries = (m.contains("vocab") ? m["vocab"].size() : 0) +
                              (j.contains("added_tokens") ? j["added_tokens"].size() : 0);
  id_limit = std::min<int64_t>(kMaxId, static_cast<int64_t>(entries) + kMaxIdGap);
  load_model(m);
  static const json kNone;  // both branches lvalues: the ternary must not copy the normalizer
  load_normalizer(j.contains("normalizer") ? j["normalizer"] : kNone);
  if (!j.contains("pre_tokenizer") || j["pre_tokenizer"].is_null())
    fail("pre_tokenizer", "missing: a byte-level BPE needs a ByteLevel pre_tokenizer");
  load_pre_tokenizer(j["pre_tokenizer"], "pre_tokenizer");
  if (pre_steps.empty()) fail("pre_tokenizer", "no ByteLevel step");
  if (j.contains("decoder") && !j["decoder"].is_null()) {
    const json& d = j["decoder"];
    if (!d.is_object() || d.value("type", std::string()) != "ByteLevel")
      fail("decoder.type", "unsupported (only ByteLevel)");
  }
  if (j.contains("added_tokens")) load_added(j["added_tokens"]);
}

void Tokenizer::Impl::load_normalizer(const json& n) {
  if (n.is_null()) return;
  if (!n.is_object() || !n.contains("type") || !n["type"].is_string()) fail("normalizer.type", "missing");
  const std::string type = n["type"].get<std::string>();
  if (type == "NFC") {
    nfc = true;
  } else if (type == "Sequence") {
    if (!n.contains("normalizers") || !n["normalizers"].is_array()) fail("normalizer.normalizers", "missing");
    for (std::size_t i = 0; i < n["normalizers"].size(); ++i) {
      const json& e = n["normalizers"][i];
      // NFC is idempotent, so any number of NFC steps is one NFC.
      if (!e.is_object() || e.value("type", std::string()) != "NFC")
        fail("normalizer.normalizers[" + std::to_string(i) + "].type", "unsupported (only NFC)");
      nfc = true;
    }
  } else {
    fail("normalizer.type", "unsupported '" + type + "' (only NFC, a Sequence of NFC, or null)");
  }
}

void Tokenizer::Impl::load_pre_tokenizer(const json& p, const std::string& field) {
  if (!p.is_object() || !p.contains("type") || !p["type"].is_string()) fail(field + ".type", "missing");
  const std::string type = p["type"].get<std::string>();
  // ByteLevel maps bytes to characters, so any later regex would see mapped text; we only
  // support it last, which is how every byte-level BPE file we know is laid out.
  if (!pre_steps.empty() && pre_steps.back().re == nullptr)
    fail(field, "steps after ByteLevel are unsupported");
  if (type == "Sequence") {
    if (!p.contains("pretokenizers") || !p["pretokenizers"].is_array()) fail(field + ".pretokenizers", "missing");
    for (std::size_t i = 0; i < p["pretokenizers"].size(); ++i)
      load_pre_tokenizer(p["pretokenizers"][i], field + ".pretokenizers[" + std::to_string(i) + "]");
  } else if (type == "Split") {
    if (p.value("behavior", std::string()) != "Isolated")
      fail(field + ".behavior", "unsupported (only Isolated)");
    if (p.value("invert", false)) fail(field + ".invert", "unsupported (only false)");
    if (!p.contains("pattern") || !p["pattern"].is_object()) fail(field + ".pattern", "missing");
    const json& pat = p["pattern"];
    PreStep st;
    if (pat.contains("Regex") && pat["Regex"].is_string()) {
      st.re = compile_regex(pat["Regex"].get<std::string>(), false, "tokenizer.json '" + source + "': " + field + ".pattern.Regex");
    } else if (pat.contains("String") && pat["String"].is_string()) {
      st.re = compile_regex(pat["String"].get<std::string>(), true, "tokenizer.json '" + source + "': " + field + ".pattern.String");
    } else {
      fail(field + ".pattern", "needs a Regex or String");
    }
    // A Split that follows another Split applies to each piece, which split_isolated does.
    pre_steps.push_back(std::move(st));
  } else if (type == "ByteLevel") {
    if (p.value("add_prefix_space", false)) fail(field + ".add_prefix_space", "unsupported (only false)");
    if (p.value("use_regex", true)) {
      PreStep st;
      st.re = compile_regex(kGpt2Pattern, false, field + " (GPT-2 regex)");
      pre_steps.push_back(std::move(st));
    }
    pre_steps.push_back(PreStep{});  // the terminal marker: byte mapping happens in encode
  } else {
    fail(field + ".type", "unsupported '" + type + "' (only Sequence, Split, ByteLevel)");
  }
}

void Tokenizer::Impl::load_model(const json& m) {
  if (!m.contains("type") || !m["type"].is_string() || m["type"].get<std::string>() != "BPE")
    fail("model.type", "missing or not \"BPE\"");
  if (m.contains("dropout") && !m["dropout"].is_null() && m["dropout"].get<double>() != 0.0)
    fail("model.dropout", "unsupported (dropout makes encoding random)");
  for (const char* k : {"continuing_subword_prefix", "end_of_word_suffix"}) {
    if (m.contains(k) && !m[k].is_null() && !(m[k].is_string() && m[k].get<std::string>().empty()))
      fail(std::string("model.") + k, "unsupported (only empty)");
  }
  if (m.contains("byte_fallback") && m["byte_fallback"].is_boolean() && m["byte_fallback"].get<bool>())
    fail("model.byte_fallback", "unsupported");
  if (m.contains("ignore_merges") && m["ignore_merges"].is_boolean()) ignore_merges = m["ignore_merges"].get<bool>();

  if (!m.contains("vocab") || !m["vocab"].is_object()) fail("model.vocab", "missing or not an object");
  for (const auto& [tok, idj] : m["vocab"].items()) {
    if (!idj.is_number_integer()) fail("model.vocab[\"" + tok + "\"]", "id is not an integer");
    const int64_t id = idj.get<int64_t>();
    if (id < 0 || id >= id_limit)
      fail("model.vocab[\"" + tok + "\"]", "id " + std::to_string(id) + " out of range (the file's " +
                                               "tokens allow ids below " + std::to_string(id_limit) + ")");
    if (!is_valid_utf8(tok)) fail("model.vocab", "token is not valid UTF-8");
    if (static_cast<std::size_t>(id) < id_present.size() && id_present[static_cast<std::size_t>(id)])
      fail("model.vocab[\"" + tok + "\"]", "id " + std::to_string(id) + " used twice");
    vocab.emplace(tok, static_cast<int32_t>(id));
    set_id(static_cast<int32_t>(id), tok);
  }

  if (!m.contains("merges") || !m["merges"].is_array()) fail("model.merges", "missing or not an array");
  const json& mg = m["merges"];
  merges.reserve(mg.size() * 2);
  for (std::size_t i = 0; i < mg.size(); ++i) {
    const std::string field = "model.merges[" + std::to_string(i) + "]";
    std::string a, b;
    const json& e = mg[i];
    if (e.is_string()) {
      // The old on-disk form "a b": byte-level tokens never contain a space (it is mapped to
      // U+0120), so exactly one space separates the two parts.
      const std::string s = e.get<std::string>();
      const auto sp = s.find(' ');
      if (sp == std::string::npos || sp == 0 || sp + 1 == s.size() || s.find(' ', sp + 1) != std::string::npos)
        fail(field, "\"" + s + "\" is not two tokens separated by one space");
      a = s.substr(0, sp);
      b = s.substr(sp + 1);
    } else if (e.is_array() && e.size() == 2 && e[0].is_string() && e[1].is_string()) {
      a = e[0].get<std::string>();
      b = e[1].get<std::string>();
    } else {
      fail(field, "neither \"a b\" nor [\"a\", \"b\"]");
    }
    const auto ia = vocab.find(a), ib = vocab.find(b), ir = vocab.find(a + b);
    if (ia == vocab.end()) fail(field, "token \"" + a + "\" is not in model.vocab");
    if (ib == vocab.end()) fail(field, "token \"" + b + "\" is not in model.vocab");
    if (ir == vocab.end()) fail(field, "merged token \"" + a + b + "\" is not in model.vocab");
    // The first occurrence of a pair keeps its rank, as in HF (later duplicates are no-ops).
    merges.emplace(pair_key(ia->second, ib->second), std::make_pair(static_cast<int32_t>(i), ir->second));
  }
}

void Tokenizer::Impl::load_added(const json& a) {
  if (a.is_null()) return;
  if (!a.is_array()) fail("added_tokens", "not an array");
  for (std::size_t i = 0; i < a.size(); ++i) {
    const std::string field = "added_tokens[" + std::to_string(i) + "]";
    const json& e = a[i];
    if (!e.is_object()) fail(field, "not an object");
    if (!e.contains("id") || !e["id"].is_number_integer()) fail(field + ".id", "missing or not an integer");
    if (!e.contains("content") || !e["content"].is_string()) fail(field + ".content", "missing or not a string");
    const int64_t id = e["id"].get<int64_t>();
    if (id < 0 || id >= id_limit)
      fail(field + ".id", std::to_string(id) + " out of range (the file's tokens allow ids below " +
                              std::to_string(id_limit) + ")");
    Added t{e["content"].get<std::string>(), static_cast<int32_t>(id), e.value("special", false),
            e.value("normalized", false)};
    if (t.content.empty()) fail(field + ".content", "empty");
    if (!is_valid_utf8(t.content)) fail(field + ".content", "not valid UTF-8");
    // These change where a token matches; silently ignoring them would tokenize differently
    // from HF, so refuse instead.
    for (const char* k : {"lstrip", "rstrip", "single_word"})
      if (e.value(k, false)) fail(field + "." + k, "unsupported (only false)");
    const auto idx = static_cast<int32_t>(added.size());
    if (added_by_content.count(t.content)) fail(field + ".content", "duplicate \"" + t.content + "\"");
    added_by_content.emplace(t.content, idx);
    added_by_id[t.id] = idx;
    set_id(t.id, t.content);
    (t.normalized ? norm_trie : raw_trie).insert(t.content, idx);
    added.push_back(std::move(t));
  }
}

// Leftmost-longest matching of added tokens (HF uses Aho-Corasick with LeftmostLongest).
// Output: (text, -1) for plain text and ("", id) for a token.
void Tokenizer::Impl::split_added(std::string_view s, const Trie& trie, bool parse_special,
                                  std::vector<std::pair<std::string_view, int32_t>>& out) const {
  if (trie.empty()) {
    if (!s.empty()) out.emplace_back(s, -1);
    return;
  }
  std::size_t text_start = 0, i = 0;
  while (i < s.size()) {
    int32_t n = 0, best = -1;
    std::size_t best_len = 0;
    for (std::size_t k = i; k < s.size(); ++k) {
      const auto& next = trie.nodes[static_cast<std::size_t>(n)].next;
      const auto it = next.find(static_cast<unsigned char>(s[k]));
      if (it == next.end()) break;
      n = it->second;
      const int32_t a = trie.nodes[static_cast<std::size_t>(n)].added;
      if (a >= 0 && (parse_special || !added[static_cast<std::size_t>(a)].special)) {
        best = a;
        best_len = k + 1 - i;
      }
    }
    if (best < 0) {
      ++i;
      continue;
    }
    if (i > text_start) out.emplace_back(s.substr(text_start, i - text_start), -1);
    out.emplace_back(std::string_view(), added[static_cast<std::size_t>(best)].id);
    i += best_len;
    text_start = i;
  }
  if (text_start < s.size()) out.emplace_back(s.substr(text_start), -1);
}

void Tokenizer::Impl::encode_normalized(std::string_view s, bool parse_special, std::vector<int32_t>& ids) const {
  std::vector<std::pair<std::string_view, int32_t>> parts;
  split_added(s, norm_trie, parse_special, parts);
  std::vector<std::string_view> pieces, next;
  for (const auto& [text, id] : parts) {
    if (id >= 0) {
      ids.push_back(id);
      continue;
    }
    pieces.assign(1, text);
    for (const PreStep& st : pre_steps) {
      if (!st.re) break;
      next.clear();
      for (std::string_view p : pieces) split_isolated(*st.re, p, next);
      pieces.swap(next);
    }
    for (std::string_view w : pieces) encode_word(w, ids);
  }
}

void Tokenizer::Impl::encode_word(std::string_view word, std::vector<int32_t>& ids) const {
  std::string key(word);
  {
    std::lock_guard<std::mutex> lk(cache_mu);
    const auto it = cache.find(key);
    if (it != cache.end()) {
      ids.insert(ids.end(), it->second.begin(), it->second.end());
      return;
    }
  }
  std::string mapped;
  mapped.reserve(word.size() * 2);
  const ByteMap& bm = byte_map();
  for (char c : word) mapped += bm.byte_to_str[static_cast<unsigned char>(c)];
  std::vector<int32_t> out;
  bpe(mapped, out);
  ids.insert(ids.end(), out.begin(), out.end());
  std::lock_guard<std::mutex> lk(cache_mu);
  if (cache.size() >= kCacheCapacity) cache.clear();
  cache.emplace(std::move(key), std::move(out));
}

// The merge loop of HF's BPE: a min-heap of candidate pairs keyed by (rank, position); a
// popped candidate is applied only if its pair still exists there and still yields the
// same token. O(n log n) in the word length, so long words (e.g. a run of digits-free
// letters thousands long) stay cheap.
void Tokenizer::Impl::bpe(const std::string& mapped, std::vector<int32_t>& ids) const {
  if (ignore_merges) {
    const auto it = vocab.find(mapped);
    if (it != vocab.end()) {
      ids.push_back(it->second);
      return;
    }
  }
  struct Sym {
    int32_t id;
    int32_t prev, next;
    bool alive;
  };
  std::vector<Sym> syms;
  syms.reserve(mapped.size());
  for (std::size_t i = 0; i < mapped.size();) {
    std::size_t n = 1;
    while (i + n < mapped.size() && (static_cast<unsigned char>(mapped[i + n]) & 0xC0) == 0x80) ++n;
    const auto it = vocab.find(mapped.substr(i, n));
    // No unk_token: a character missing from the vocab is dropped, as HF does.
    if (it != vocab.end()) {
      const auto k = static_cast<int32_t>(syms.size());
      syms.push_back({it->second, k - 1, k + 1, true});
    }
    i += n;
  }
  if (syms.empty()) return;
  syms.back().next = -1;

  struct Cand {
    int32_t rank, pos, new_id;
    bool operator>(const Cand& o) const { return rank != o.rank ? rank > o.rank : pos > o.pos; }
  };
  std::priority_queue<Cand, std::vector<Cand>, std::greater<Cand>> heap;
  auto push = [&](int32_t pos) {
    const int32_t nx = syms[static_cast<std::size_t>(pos)].next;
    if (nx < 0) return;
    const auto it = merges.find(pair_key(syms[static_cast<std::size_t>(pos)].id, syms[static_cast<std::size_t>(nx)].id));
    if (it != merges.end()) heap.push({it->second.first, pos, it->second.second});
  };
  for (int32_t i = 0; i + 1 < static_cast<int32_t>(syms.size()); ++i) push(i);
  while (!heap.empty()) {
    const Cand c = heap.top();
    heap.pop();
    Sym& s = syms[static_cast<std::size_t>(c.pos)];
    if (!s.alive || s.next < 0) continue;
    Sym& r = syms[static_cast<std::size_t>(s.next)];
    const auto it = merges.find(pair_key(s.id, r.id));
    if (it == merges.end() || it->second.second != c.new_id) continue;
    s.id = c.new_id;
    r.alive = false;
    s.next = r.next;
    if (r.next >= 0) syms[static_cast<std::size_t>(r.next)].prev = c.pos;
    if (s.prev >= 0) push(s.prev);
    push(c.pos);
  }
  for (const Sym& s : syms)
    if (s.alive) ids.push_back(s.id);
}

// ------------------------------------------------------------------ Tokenizer

Tokenizer::Tokenizer(std::shared_ptr<const Impl> impl) : impl_(std::move(impl)) {}

Tokenizer Tokenizer::from_file(const std::string& path) {
  return from_json_text(bla::common::read_file<TokenizerError>(path, "a tokenizer.json"), path);
}

Tokenizer Tokenizer::from_json_text(std::string_view text, const std::string& source_name) {
  auto impl = std::make_shared<Impl>();
  impl->source = source_name;
  if (const std::size_t deep = bla::common::json_nesting_beyond(text); deep != std::string_view::npos)
    throw TokenizerError("tokenizer.json '" + source_name + "': (top level): nested more than " +
                         std::to_string(bla::common::kMaxJsonNesting) + " levels deep at byte " + std::to_string(deep));
  json j;
  try {
    j = json::parse(text.begin(), text.end());
  } catch (const json::exception& e) {
    throw TokenizerError("tokenizer.json '" + source_name + "': (top level): not valid JSON: " + e.what());
  }
  try {
    impl->load(j);
  } catch (const json::exception& e) {
    // A field of the wrong JSON type somewhere we did not check explicitly.
    throw TokenizerError("tokenizer.json '" + source_name + "': unexpected field type: " + e.what());
  }
  return Tokenizer(std::move(impl));
}

std::vector<int32_t> Tokenizer::encode(std::string_view utf8, bool parse_special) const {
  const Impl& im = *impl_;
  std::string valid;
  if (!is_valid_utf8(utf8)) {
    valid = utf8_lossy(utf8);
    utf8 = valid;
  }
  std::vector<int32_t> ids;
  std::vector<std::pair<std::string_view, int32_t>> parts;
  im.split_added(utf8, im.raw_trie, parse_special, parts);
  for (const auto& [text, id] : parts) {
    if (id >= 0) {
      ids.push_back(id);
      continue;
    }
    bool ascii = true;
    for (char c : text) ascii = ascii && static_cast<unsigned char>(c) < 0x80;
    if (!im.nfc || ascii) {  // ASCII is always NFC: skip the allocation
      im.encode_normalized(text, parse_special, ids);
      continue;
    }
    utf8proc_uint8_t* out = nullptr;
    // Given an explicit length (not NULLTERM), utf8proc also keeps embedded NUL bytes.
    const utf8proc_ssize_t n = utf8proc_map(reinterpret_cast<const utf8proc_uint8_t*>(text.data()),
                                            static_cast<utf8proc_ssize_t>(text.size()), &out,
                                            static_cast<utf8proc_option_t>(UTF8PROC_STABLE | UTF8PROC_COMPOSE));
    if (n < 0) {
      std::free(out);
      throw TokenizerError(std::string("encode: NFC failed: ") + utf8proc_errmsg(n));
    }
    std::string norm(reinterpret_cast<const char*>(out), static_cast<std::size_t>(n));
    std::free(out);
    im.encode_normalized(norm, parse_special, ids);
  }
  return ids;
}

std::string Tokenizer::decode(const std::vector<int32_t>& ids, bool skip_special) const {
  const Impl& im = *impl_;
  const ByteMap& bm = byte_map();
  std::string bytes;
  for (int32_t id : ids) {
    if (id < 0 || static_cast<std::size_t>(id) >= im.id_present.size() || !im.id_present[static_cast<std::size_t>(id)])
      continue;
    const auto ad = im.added_by_id.find(id);
    if (skip_special && ad != im.added_by_id.end() && im.added[static_cast<std::size_t>(ad->second)].special) continue;
    const std::string& tok = im.id_to_token[static_cast<std::size_t>(id)];
    // HF's ByteLevel decoder maps every character back to its byte; a token with a character
    // outside the byte alphabet (e.g. an added token containing a space) is kept verbatim.
    std::string piece;
    bool all_mapped = true;
    for (std::size_t i = 0; i < tok.size();) {
      uint32_t cp = 0;
      std::size_t bad = 0;
      const std::size_t n = decode_utf8(tok, i, cp, bad);  // tokens were checked at load
      if (n == 0 || cp >= 512 || bm.cp_to_byte[cp] < 0) {
        all_mapped = false;
        break;
      }
      piece += static_cast<char>(bm.cp_to_byte[cp]);
      i += n;
    }
    bytes += all_mapped ? piece : tok;
  }
  return utf8_lossy(bytes);
}

std::optional<int32_t> Tokenizer::token_id(std::string_view token) const {
  const std::string key(token);
  const auto a = impl_->added_by_content.find(key);
  if (a != impl_->added_by_content.end()) return impl_->added[static_cast<std::size_t>(a->second)].id;
  const auto v = impl_->vocab.find(key);
  if (v != impl_->vocab.end()) return v->second;
  return std::nullopt;
}

std::string Tokenizer::token(int32_t id) const {
  if (id < 0 || static_cast<std::size_t>(id) >= impl_->id_present.size() || !impl_->id_present[static_cast<std::size_t>(id)])
    throw TokenizerError("tokenizer '" + impl_->source + "': no token with id " + std::to_string(id));
  return impl_->id_to_token[static_cast<std::size_t>(id)];
}

std::size_t Tokenizer::vocab_size() const { return impl_->id_to_token.size(); }

}  // namespace bla::lm
