#!/usr/bin/env node
// llama.cpp (the prebuilt CPU build inside node-llama-cpp) on a GGUF written by
// `bla export-gguf`, driven with token ids only (its tokenizer is never used), so the same
// positions the runtime computes are computed here.
//
//   node llama_bench.mjs eval  --model F.gguf --tokens 1,2,3 [--steps 4] [--threads 2] [--probs]
//       -> {"tokens": [greedy continuation], "probs": [n_vocab probabilities after the prompt]}
//   node llama_bench.mjs bench --model F.gguf [--threads 2] [--prefill 16,64,256]
//       [--decode-steps 16] [--decision 69,3] [--cached-prefix 60] [--min-time 1] [--max-id N]
//   both: [--kv-type F16|F32] [--flash-attention on|off|auto] (defaults: F32 and off for eval,
//         llama.cpp's own F16 and auto for bench)
//       -> {"prefill_tokens_per_s": {...}, "decode_ms_per_token": x, "decision_ms_uncached": y, ...}
//
// node-llama-cpp exposes no raw logits: `probs` is the softmax of the logits (temperature 1,
// no top-k/top-p/min-p), from which a caller gets the logits up to a constant (log p).
// It is found through $BLA_LLAMA_CPP_DIR or ~/.cache/bla_drone/llama_cpp (scripts/install_llama_cpp).
import { createRequire } from "node:module";
import os from "node:os";
import path from "node:path";
import { pathToFileURL } from "node:url";

function parseArgs(argv) {
  const mode = argv[0];
  const opts = {};
  for (let i = 1; i < argv.length; ++i) {
    const a = argv[i];
    if (!a.startsWith("--")) throw new Error(`unexpected argument ${a}`);
    const key = a.slice(2);
    if (key === "probs") { opts.probs = true; continue; }
    if (i + 1 >= argv.length) throw new Error(`--${key} needs a value`);
    opts[key] = argv[++i];
  }
  return { mode, opts };
}

const ints = (s) => String(s).split(",").filter((x) => x.length > 0).map((x) => {
  const v = Number(x);
  if (!Number.isInteger(v) || v < 0) throw new Error(`not a non-negative integer: ${x}`);
  return v;
});

async function loadLlamaModule() {
  const dir = process.env.BLA_LLAMA_CPP_DIR || path.join(os.homedir(), ".cache", "bla_drone", "llama_cpp");
  const require = createRequire(path.join(dir, "package.json"));
  let entry;
  try {
    entry = require.resolve("node-llama-cpp");
  } catch {
    throw new Error(`node-llama-cpp is not installed in ${dir} (run scripts/install_llama_cpp)`);
  }
  return { mod: await import(pathToFileURL(entry).href), dir };
}

// Deterministic ids in [0, maxId): a fixed LCG so every engine can be fed the same kind of
// prompt without sharing a file (which ids they are does not change the work).
function pseudoTokens(n, maxId, seed) {
  let s = (seed >>> 0) || 1;
  const out = [];
  for (let i = 0; i < n; ++i) {
    s = (Math.imul(s, 1664525) + 1013904223) >>> 0;
    out.push(s % maxId);
  }
  return out;
}

const now = () => Number(process.hrtime.bigint()) / 1e6;  // ms
const median = (v) => {
  const s = [...v].sort((a, b) => a - b);
  const m = s.length >> 1;
  return s.length % 2 ? s[m] : (s[m - 1] + s[m]) / 2;
};

const GREEDY = { temperature: 0 };

// Rows of the embedding (= tokens listed in the GGUF, padding included).
function vocabSize(model) {
  const t = model.fileInfo?.metadata?.tokenizer?.ggml?.tokens;
  if (!t || !t.length) throw new Error("cannot read the vocabulary size from the GGUF metadata");
  return t.length;
}

// Evaluates `tokens` after what the sequence holds; the last one yields the next greedy token
// (so its logits are computed, as in the runtime's prefill). Returns that token.
// `probsOver` > 0: also return the probabilities of all that many tokens (top-k = the whole
// vocabulary, no top-p/min-p: node-llama-cpp's defaults would keep only the first few).
async function evalAndPick(seq, tokens, probsOver = 0) {
  const options = probsOver > 0 ? { temperature: 1, topK: probsOver, topP: 1, minP: 0 } : GREEDY;
  const input = tokens.map((t, i) => (i === tokens.length - 1
    ? [t, { generateNext: { token: true, probabilities: probsOver > 0, options } }]
    : t));
  const out = await seq.controlledEvaluate(input);
  const last = out[tokens.length - 1];
  if (last == null || last.next == null) throw new Error("llama.cpp returned no result for the last token");
  return last.next;
}

// Repeats fn() (after one warm-up call) until minMs has passed and at least `minReps` runs
// were timed; returns the median ms.
async function timeIt(fn, minMs, minReps = 3) {
  await fn();
  const times = [];
  const start = now();
  while (times.length < minReps || now() - start < minMs) {
    const t0 = now();
    await fn();
    times.push(now() - t0);
    if (times.length >= 1000) break;
  }
  return median(times);
}

async function main() {
  const { mode, opts } = parseArgs(process.argv.slice(2));
  if (mode !== "eval" && mode !== "bench") throw new Error("usage: llama_bench.mjs eval|bench --model F.gguf ...");
  if (!opts.model) throw new Error("--model F.gguf is required");
  const threads = Number(opts.threads ?? 2);
  const { mod, dir } = await loadLlamaModule();
  const { getLlama, LlamaLogLevel } = mod;
  // CPU only, the prebuilt binary as shipped (never a local build), threads fixed.
  const llama = await getLlama({ gpu: false, build: "never", maxThreads: threads, logLevel: LlamaLogLevel.error });
  const model = await llama.loadModel({ modelPath: path.resolve(opts.model), gpuLayers: 0 });
  const contextSize = Number(opts["context"] ?? 1024);
  // KV cache: llama.cpp's default (F16) for bench; eval keeps it in F32 like the runtime so
  // the comparison measures the weights' arithmetic, not the cache's rounding (--kv-type).
  // Flash attention: llama.cpp's "auto" (on for CPU) for bench; off for eval, where it moves
  // log-probabilities by ~1e-2 on the test model (--flash-attention on|off|auto).
  const kvType = opts["kv-type"] ?? (mode === "eval" ? "F32" : "F16");
  const fa = opts["flash-attention"] ?? (mode === "eval" ? "off" : "auto");
  const flashAttention = fa === "auto" ? "auto" : fa === "on";
  const context = await model.createContext({
    contextSize, batchSize: Math.min(contextSize, 512), sequences: 1, threads: { ideal: threads, min: threads },
    flashAttention, experimentalKvCacheKeyType: kvType, experimentalKvCacheValueType: kvType,
  });
  const seq = context.getSequence();
  const result = { engine: "llama.cpp", model: opts.model, threads, harness_dir: dir,
    node_llama_cpp: mod.getModuleVersion ? await mod.getModuleVersion() : undefined,
    llama_cpp_release: llama.llamaCppRelease?.release, build: llama.buildType, kv_cache_type: kvType,
    flash_attention: fa };

  if (mode === "eval") {
    const prompt = ints(opts.tokens ?? "");
    if (prompt.length === 0) throw new Error("--tokens must list at least one id");
    const steps = Number(opts.steps ?? 1);
    await seq.clearHistory();
    const tokens = [];
    // The first choice, and the probabilities it was made from (when asked).
    const n = opts.probs ? vocabSize(model) : 0;
    let next = await evalAndPick(seq, prompt, n);
    if (opts.probs) {
      const dense = new Array(n).fill(0);
      let best = -1, bestP = -1;
      for (const [tok, p] of next.probabilities) {
        if (tok < n) dense[tok] = p;
        if (p > bestP || (p === bestP && tok < best)) { bestP = p; best = tok; }
      }
      result.probs = dense;
      // Greedy = the most probable token (ties: lowest id, as the runtime breaks them).
      tokens.push(best);
      // The probability-sampling call computed the same logits; re-pick greedily from here on.
    } else {
      tokens.push(next.token);
    }
    for (let s = 1; s < steps; ++s) {
      next = await evalAndPick(seq, [tokens[tokens.length - 1]]);
      tokens.push(next.token);
    }
    result.tokens = tokens;
  } else {
    const minMs = 1000 * Number(opts["min-time"] ?? 1);
    const maxId = Number(opts["max-id"] ?? 1000);
    const lengths = ints(opts.prefill ?? "16,64,256");
    const decodeSteps = Number(opts["decode-steps"] ?? 16);
    const [decisionLen, decisionTokens] = ints(opts.decision ?? "69,3");
    const cachedPrefix = Number(opts["cached-prefix"] ?? 60);
    result.prefill_tokens_per_s = {};
    for (const n of lengths) {
      const toks = pseudoTokens(n, maxId, 11 + n);
      const ms = await timeIt(async () => { await seq.clearHistory(); await evalAndPick(seq, toks); }, minMs);
      result.prefill_tokens_per_s[n] = (1000 * n) / ms;
    }
    // Decode: a 16-token prompt, then `decodeSteps` single-token steps, each computing the
    // whole vocabulary's logits and the greedy pick.
    {
      const prompt = pseudoTokens(16, maxId, 5);
      const per = [];
      const start = now();
      await seq.clearHistory();
      await evalAndPick(seq, prompt);  // warm-up
      while (per.length < 3 || now() - start < minMs) {
        await seq.clearHistory();
        let t = (await evalAndPick(seq, prompt)).token;
        const t0 = now();
        for (let s = 0; s < decodeSteps; ++s) t = (await evalAndPick(seq, [t])).token;
        per.push((now() - t0) / decodeSteps);
        if (per.length >= 200) break;
      }
      result.decode_ms_per_token = median(per);
    }
    // One BLA-like decision: the whole prompt, then (decisionTokens - 1) decode steps.
    const decision = pseudoTokens(decisionLen, maxId, 3);
    const runDecision = async (fromIndex) => {
      let t = (await evalAndPick(seq, decision.slice(fromIndex))).token;
      for (let s = 1; s < decisionTokens; ++s) t = (await evalAndPick(seq, [t])).token;
    };
    result.decision_ms_uncached = await timeIt(async () => { await seq.clearHistory(); await runDecision(0); }, minMs);
    // Cached: the instruction prefix stays in the KV cache; only the rest is recomputed.
    if (cachedPrefix > 0 && cachedPrefix < decisionLen) {
      await seq.clearHistory();
      await runDecision(0);
      result.decision_ms_cached = await timeIt(async () => {
        await seq.eraseContextTokenRanges([{ start: cachedPrefix, end: seq.nextTokenIndex }]);
        await runDecision(cachedPrefix);
      }, minMs);
    }
    result.decision = { prompt_tokens: decisionLen, generated_tokens: decisionTokens, cached_prefix: cachedPrefix };
    result.decode_steps = decodeSteps;
  }
  await context.dispose();
  await model.dispose();
  await llama.dispose();
  process.stdout.write(JSON.stringify(result) + "\n");
}

main().catch((e) => {
  process.stderr.write(`llama_bench: ${e && e.message ? e.message : e}\n`);
  process.exit(1);
});
