// The shared-softmax kernel's core on the CPU, compiled on first use by native_core.py.
//
// What it computes is what shared_softmax.py's eager blocks compute, for every pair at once:
//
// * forward: each map's softmax over the keys, once, times the pair's full-width value; then,
//   row by row, the pair's output D = A2 − λ·A1, its RMSNorm (D / rms(D) · w), and the norms
//   ‖D‖ and ‖(A1 + A2)/2‖ of the CMRR term;
// * backward: from the head outputs' gradient, row by row, the gradients of D and of the two
//   maps' outputs (through the norm and the CMRR term's row coefficients), then the gradients
//   of q, k and v (FlashAttention's scheme: the maps are recomputed from the saved
//   log-sum-exp), and each pair's parts of the gradients of λ and of the norm's weight.
//
// Why compiled: in eager PyTorch every elementwise pass is a separate call that streams its
// tensor through memory; at the sizes of a small model (tens of tokens, a few pairs) the calls
// cost more than the products. Here each thread takes its own tasks, a tile of the maps stays
// in that core's cache from its q·kᵀ product to its value product, the softmax and the row
// passes are fused vectorised loops, and q, k, v, the head outputs and every gradient are read
// and written in place, in the projections' token-major layout: no copies in or out.
//
// The products are BLAS sgemm calls on the tensors' memory (the sgemm_ that libtorch_cpu
// exports, from its MKL), single-threaded inside the parallel region; where libtorch_cpu
// exports none, ATen's addmm on views of the same memory. No sum is split between threads, so
// the result does not depend on the thread count.
//
// Axes: b batch, h pairs, g = 2h maps, P = b·h pairs flattened (p = batch·h + pair), t the
// two maps of a pair (A2 first, then A1), n queries, r the query rows of a tile, m keys, e the
// q/k width, f the value width (2e).
// Layouts (inner stride 1, otherwise any strides): q (b, n, g, e), k (b, m, g, e),
// v (b, m, h, f), heads (b, n, h, f), their gradients alike; mask (P, 2|1, n|1, m) additive
// or absent; maps (P, 2, n, f) the normalised map outputs, neg_lse (P, 2, n) =
// −log Σ_j exp(s_ij), diff_norm and cm_norm (P, n), inv_rms (P, n); alpha, beta (P, n).

#if defined(__AVX512F__)
#define CPU_CAPABILITY AVX512
#define CPU_CAPABILITY_AVX512
#elif defined(__AVX2__)
#define CPU_CAPABILITY AVX2
#define CPU_CAPABILITY_AVX2
#endif

#include <ATen/ATen.h>
#include <ATen/Parallel.h>
#include <ATen/cpu/vec/functional.h>
#include <ATen/cpu/vec/vec.h>
#include <omp.h>
#include <torch/library.h>

#include <algorithm>
#include <cmath>
#include <cstring>
#include <limits>
#include <optional>
#include <vector>

// Fortran BLAS, as libtorch_cpu exports it from its MKL (LP64). Weak: null where it does not.
extern "C" void sgemm_(const char* transa, const char* transb, const int* m, const int* n,
                       const int* k, const float* alpha, const float* a, const int* lda,
                       const float* b, const int* ldb, const float* beta, float* c,
                       const int* ldc) __attribute__((weak));

namespace {

using at::Tensor;
using Vec = at::vec::Vectorized<float>;

constexpr float kMinusInf = -std::numeric_limits<float>::infinity();

// ---------------------------------------------------------------- products

// C (M×N, row stride ldc) = alpha · op(A) · op(B) + beta · C, all row-major: op(A) is M×K,
// stored M×K (lda) or, with trans_a, K×M (lda); op(B) is K×N, stored K×N or, with trans_b,
// N×K (ldb).
void gemm(bool trans_a, bool trans_b, int64_t M, int64_t N, int64_t K, float alpha,
          const float* A, int64_t lda, const float* B, int64_t ldb, float beta, float* C,
          int64_t ldc) {
  if (M == 0 || N == 0) return;
  if (sgemm_ != nullptr) {
    // Row-major C = op(A)·op(B) is column-major Cᵀ = op(B)ᵀ·op(A)ᵀ: swap the operands.
    const char ta = trans_a ? 'T' : 'N', tb = trans_b ? 'T' : 'N';
    const int m = static_cast<int>(N), n = static_cast<int>(M), k = static_cast<int>(K);
    const int la = static_cast<int>(ldb), lb = static_cast<int>(lda);
    const int lc = static_cast<int>(ldc);
    sgemm_(&tb, &ta, &m, &n, &k, &alpha, B, &la, A, &lb, &beta, C, &lc);
    return;
  }
  at::AutoDispatchBelowADInplaceOrView below_autograd;
  const auto options = at::TensorOptions().dtype(at::kFloat);
  auto view = [&](const float* data, int64_t rows, int64_t cols, int64_t ld, bool trans) {
    Tensor x = at::from_blob(const_cast<float*>(data), trans ? at::IntArrayRef{cols, rows}
                                                             : at::IntArrayRef{rows, cols},
                             {ld, 1}, options);
    return trans ? x.t() : x;
  };
  Tensor c = at::from_blob(C, {M, N}, {ldc, 1}, options);
  at::addmm_out(c, c, view(A, M, K, lda, trans_a), view(B, K, N, ldb, trans_b), beta, alpha);
}

// ---------------------------------------------------------------- row loops

// Exponentials are ATen's exp_u20 (a polynomial within 20 ulp, as ATen's own CPU flash
// attention uses): a third of a small pair's forward went to the 1-ulp exp before.

float row_max(const float* row, int64_t m) {
  const int64_t width = Vec::size();
  Vec best(kMinusInf);
  int64_t j = 0;
  for (; j + width <= m; j += width) best = at::vec::maximum(best, Vec::loadu(row + j));
  float result = at::vec::vec_reduce_all<float>(
      [](Vec& a, Vec& b) { return at::vec::maximum(a, b); }, best);
  for (; j < m; ++j) result = std::max(result, row[j]);
  return result;
}

// row ← exp(row − shift) in place; returns the sum of the new row.
float exp_shifted_sum(float* row, int64_t m, float shift) {
  const int64_t width = Vec::size();
  const Vec shift_vec(shift);
  Vec total(0.f);
  int64_t j = 0;
  for (; j + width <= m; j += width) {
    Vec x = (Vec::loadu(row + j) - shift_vec).exp_u20();
    x.store(row + j);
    total = total + x;
  }
  float result = at::vec::vec_reduce_all<float>([](Vec& a, Vec& b) { return a + b; }, total);
  for (; j < m; ++j) {
    row[j] = std::exp(row[j] - shift);
    result += row[j];
  }
  return result;
}

// probs ← exp(scores + neg_lse) (the map, in place of its scores); grads ← (grads + neg_dot)
// · probs: dS = P ∘ (dP − rowsum(P ∘ dP)), in place of dP. One row.
void probs_and_score_grads(float* scores, float* grads, int64_t m, float neg_lse,
                           float neg_dot) {
  const int64_t width = Vec::size();
  const Vec lse_vec(neg_lse), dot_vec(neg_dot);
  int64_t j = 0;
  for (; j + width <= m; j += width) {
    Vec probs = (Vec::loadu(scores + j) + lse_vec).exp_u20();
    probs.store(scores + j);
    ((Vec::loadu(grads + j) + dot_vec) * probs).store(grads + j);
  }
  for (; j < m; ++j) {
    scores[j] = std::exp(scores[j] + neg_lse);
    grads[j] = (grads[j] + neg_dot) * scores[j];
  }
}

float dot(const float* a, const float* b, int64_t f) {
  const int64_t width = Vec::size();
  Vec total(0.f);
  int64_t c = 0;
  for (; c + width <= f; c += width) total = at::vec::fmadd(Vec::loadu(a + c), Vec::loadu(b + c), total);
  float result = at::vec::vec_reduce_all<float>([](Vec& x, Vec& y) { return x + y; }, total);
  for (; c < f; ++c) result += a[c] * b[c];
  return result;
}

// ---------------------------------------------------------------- addressing

// A token-major tensor's rows for one pair (or one map of a pair): row i is at base + i·step.
struct Rows {
  float* base;
  int64_t step;
  float* row(int64_t i) const { return base + i * step; }
};

struct Shapes {
  int64_t b, h, n, m, e, f;
  int64_t pairs() const { return b * h; }
};

// Map t of pair p of a (b, X, g, e) tensor: X rows of e.
Rows map_rows(const Tensor& x, int64_t p, int64_t t, int64_t h) {
  const int64_t batch = p / h, pair = p % h;
  return {x.data_ptr<float>() + batch * x.stride(0) + (2 * pair + t) * x.stride(2),
          x.stride(1)};
}

// Pair p of a (b, X, h, f) tensor: X rows of f.
Rows pair_rows(const Tensor& x, int64_t p, int64_t h) {
  const int64_t batch = p / h, pair = p % h;
  return {x.data_ptr<float>() + batch * x.stride(0) + pair * x.stride(2), x.stride(1)};
}

// Adds the mask's rows [r0, r0 + r) of map t of pair p to the scores tile (r, m), and sets
// the future keys j > i of a causal mask (query i attends keys 0..i) to −inf.
void mask_scores(float* scores, int64_t r, int64_t m, const std::optional<Tensor>& mask,
                 int64_t p, int64_t t, int64_t r0, bool causal) {
  if (mask.has_value()) {
    const Tensor& x = *mask;
    const float* map = x.data_ptr<float>() + p * x.stride(0) + (x.size(1) == 1 ? 0 : t) * x.stride(1);
    const bool one_row = x.size(2) == 1;
    for (int64_t i = 0; i < r; ++i) {
      const float* add = map + (one_row ? 0 : (r0 + i) * x.stride(2));
      float* row = scores + i * m;
      int64_t j = 0;
      for (; j + Vec::size() <= m; j += Vec::size()) {
        (Vec::loadu(row + j) + Vec::loadu(add + j)).store(row + j);
      }
      for (; j < m; ++j) row[j] += add[j];
    }
  }
  if (causal) {
    for (int64_t i = 0; i < r; ++i) {
      std::fill(scores + i * m + std::min(m, r0 + i + 1), scores + (i + 1) * m, kMinusInf);
    }
  }
}

// ---------------------------------------------------------------- checks

void check_float(const Tensor& x, const char* name) {
  TORCH_CHECK(x.device().is_cpu() && x.scalar_type() == at::kFloat,
              "shared_softmax_core: ", name, " must be a float32 CPU tensor");
  TORCH_CHECK(x.stride(-1) == 1, "shared_softmax_core: ", name,
              "'s last dimension must be dense");
}

void check_shape(const Tensor& x, at::IntArrayRef sizes, const char* name) {
  check_float(x, name);
  TORCH_CHECK(x.sizes() == sizes, "shared_softmax_core: ", name, " must have shape ", sizes,
              ", got ", x.sizes());
}

void check_contiguous(const Tensor& x, at::IntArrayRef sizes, const char* name) {
  check_shape(x, sizes, name);
  TORCH_CHECK(x.is_contiguous(), "shared_softmax_core: ", name, " must be contiguous");
}

Shapes check_inputs(const Tensor& q, const Tensor& k, const Tensor& v,
                    const std::optional<Tensor>& mask) {
  check_float(q, "q");
  check_float(k, "k");
  check_float(v, "v");
  TORCH_CHECK(q.dim() == 4 && k.dim() == 4 && v.dim() == 4 && q.size(0) == k.size(0) &&
                  q.size(0) == v.size(0) && q.size(2) == k.size(2) && q.size(2) == 2 * v.size(2) &&
                  q.size(3) == k.size(3) && k.size(1) == v.size(1),
              "shared_softmax_core: expected q (b, n, 2h, e), k (b, m, 2h, e), v (b, m, h, f)");
  const Shapes s{q.size(0), v.size(2), q.size(1), k.size(1), q.size(3), v.size(3)};
  if (mask.has_value()) {
    TORCH_CHECK(mask->dim() == 4 && mask->size(0) == s.pairs() && mask->size(3) == s.m &&
                    (mask->size(1) == 1 || mask->size(1) == 2) &&
                    (mask->size(2) == 1 || mask->size(2) == s.n) &&
                    mask->scalar_type() == at::kFloat && mask->stride(-1) == 1,
                "shared_softmax_core: expected a float32 mask (P, 2|1, n|1, m)");
  }
  return s;
}

int threads() { return std::max(1, at::get_num_threads()); }

// The head norm's weight times the layer's output scale (1 − λ_init), or nothing without the
// norm: the norm's output is D / rms(D) · w · scale.
std::vector<float> scaled_weight(const std::optional<Tensor>& norm_weight, double output_scale,
                                 int64_t f) {
  if (!norm_weight.has_value()) return {};
  check_contiguous(*norm_weight, {f}, "norm_weight");
  const float* w = norm_weight->data_ptr<float>();
  std::vector<float> scaled(f);
  for (int64_t c = 0; c < f; ++c) scaled[c] = w[c] * static_cast<float>(output_scale);
  return scaled;
}

// Both maps' unnormalised weights exp(s − max s) of a tile's rows [r0, r0 + r) of pair p,
// into tile (2r, m) (map t's rows at t·r); their row sums into sums (2r); with neg_lse, each
// row's −log-sum-exp into neg_lse (P, 2, n).
void tile_weights(const Tensor& q, const Tensor& k, const std::optional<Tensor>& mask, bool causal,
                  float scale, int64_t p, int64_t r0, int64_t r, int64_t h, float* tile,
                  float* sums, const Tensor* neg_lse) {
  const int64_t n = q.size(1), m = k.size(1), e = q.size(3);
  for (int64_t t = 0; t < 2; ++t) {
    const Rows queries = map_rows(q, p, t, h), keys = map_rows(k, p, t, h);
    float* scores = tile + t * r * m;
    gemm(false, true, r, m, e, scale, queries.row(r0), queries.step, keys.base, keys.step, 0.f,
         scores, m);
    mask_scores(scores, r, m, mask, p, t, r0, causal);
    float* lse = neg_lse != nullptr ? neg_lse->data_ptr<float>() + (p * 2 + t) * n + r0 : nullptr;
    for (int64_t i = 0; i < r; ++i) {
      float* row = scores + i * m;
      const float shift = row_max(row, m);
      sums[t * r + i] = exp_shifted_sum(row, m, shift);
      if (lse != nullptr) lse[i] = -shift - std::log(sums[t * r + i]);
    }
  }
}

// ---------------------------------------------------------------- forward

// The maps of every pair, their log-sum-exp, and the heads' outputs with the CMRR norms.
// Each thread takes (pair, query tile) tasks; the tile's rows of both maps are finished
// (products, softmax, D, norm) before the next task.
void forward(const Tensor& q, const Tensor& k, const Tensor& v, const std::optional<Tensor>& mask,
             bool causal, int64_t rows, double scale, double lam,
             const std::optional<Tensor>& norm_weight, double output_scale, double eps,
             const Tensor& maps,
             const Tensor& neg_lse, const Tensor& heads, const Tensor& diff_norm,
             const Tensor& cm_norm, const Tensor& inv_rms) {
  const Shapes s = check_inputs(q, k, v, mask);
  const int64_t pairs = s.pairs(), n = s.n, m = s.m, f = s.f, h = s.h;
  TORCH_CHECK(rows > 0, "shared_softmax_core: rows must be positive");
  check_contiguous(maps, {pairs, 2, n, f}, "maps");
  check_contiguous(neg_lse, {pairs, 2, n}, "neg_lse");
  check_shape(heads, {s.b, n, h, f}, "heads");
  check_contiguous(diff_norm, {pairs, n}, "diff_norm");
  check_contiguous(cm_norm, {pairs, n}, "cm_norm");
  check_contiguous(inv_rms, {pairs, n}, "inv_rms");
  const std::vector<float> scaled = scaled_weight(norm_weight, output_scale, f);
  const float* weight = scaled.empty() ? nullptr : scaled.data();
  const float lambda = static_cast<float>(lam), epsilon = static_cast<float>(eps);
  const int64_t tiles = (n + rows - 1) / rows, tasks = pairs * tiles;
  const int64_t most = std::min(rows, n);
#pragma omp parallel num_threads(threads())
  {
    // Both maps' rows of a tile, (2r, m) and (2r, f): the pair's value multiplies both at once.
    std::vector<float> tile(2 * most * m), products(2 * most * f), sums(2 * most);
#pragma omp for schedule(static)
    for (int64_t task = 0; task < tasks; ++task) {
      const int64_t p = task / tiles, r0 = (task % tiles) * rows, r = std::min(rows, n - r0);
      const Rows values = pair_rows(v, p, h);
      tile_weights(q, k, mask, causal, static_cast<float>(scale), p, r0, r, h, tile.data(),
                   sums.data(), &neg_lse);
      gemm(false, false, 2 * r, f, m, 1.f, tile.data(), m, values.base, values.step, 0.f,
           products.data(), f);
      for (int64_t t = 0; t < 2; ++t) {  // normalised after the product: r·f divisions
        for (int64_t i = 0; i < r; ++i) {
          const Vec divisor(sums[t * r + i]);
          const float* from = products.data() + (t * r + i) * f;
          float* row = maps.data_ptr<float>() + ((p * 2 + t) * n + r0 + i) * f;
          int64_t c = 0;
          for (; c + Vec::size() <= f; c += Vec::size()) {
            (Vec::loadu(from + c) / divisor).store(row + c);
          }
          for (; c < f; ++c) row[c] = from[c] / sums[t * r + i];
        }
      }
      // D = A2 − λ·A1 of the tile's rows, its norm, and the head output.
      const Rows out_rows = pair_rows(heads, p, h);
      for (int64_t i = r0; i < r0 + r; ++i) {
        const float* a2 = maps.data_ptr<float>() + ((p * 2) * n + i) * f;
        const float* a1 = a2 + n * f;
        float* head = out_rows.row(i);
        const Vec lam_vec(lambda), half(0.5f);
        Vec dd(0.f), cc(0.f);
        int64_t c = 0;
        for (; c + Vec::size() <= f; c += Vec::size()) {
          const Vec x2 = Vec::loadu(a2 + c), x1 = Vec::loadu(a1 + c);
          const Vec d = x2 - lam_vec * x1, cm = (x1 + x2) * half;
          d.store(head + c);
          dd = at::vec::fmadd(d, d, dd);
          cc = at::vec::fmadd(cm, cm, cc);
        }
        float d_sq = at::vec::vec_reduce_all<float>([](Vec& x, Vec& y) { return x + y; }, dd);
        float c_sq = at::vec::vec_reduce_all<float>([](Vec& x, Vec& y) { return x + y; }, cc);
        for (; c < f; ++c) {
          const float d = a2[c] - lambda * a1[c], cm = 0.5f * (a1[c] + a2[c]);
          head[c] = d;
          d_sq += d * d;
          c_sq += cm * cm;
        }
        diff_norm.data_ptr<float>()[p * n + i] = std::sqrt(d_sq);
        cm_norm.data_ptr<float>()[p * n + i] = std::sqrt(c_sq);
        if (weight != nullptr) {  // RMSNorm over the f channels, times the (scaled) weight
          const float inv = 1.f / std::sqrt(d_sq / static_cast<float>(f) + epsilon);
          inv_rms.data_ptr<float>()[p * n + i] = inv;
          const Vec inv_vec(inv);
          c = 0;
          for (; c + Vec::size() <= f; c += Vec::size()) {
            (Vec::loadu(head + c) * inv_vec * Vec::loadu(weight + c)).store(head + c);
          }
          for (; c < f; ++c) head[c] = head[c] * inv * weight[c];
        }
      }
    }
  }
}

// Inference (no gradients, no CMRR term): the same head outputs as ``forward`` with half its
// value products. D = A2 − λ·A1 = (P2 − λ·P1)·v, so each tile combines its two normalised maps
// into one and multiplies the value once; the maps' outputs are not kept.
void forward_inference(const Tensor& q, const Tensor& k, const Tensor& v,
                       const std::optional<Tensor>& mask, bool causal, int64_t rows,
                       double scale, double lam, const std::optional<Tensor>& norm_weight,
                       double output_scale, double eps, const Tensor& heads) {
  const Shapes s = check_inputs(q, k, v, mask);
  const int64_t pairs = s.pairs(), n = s.n, m = s.m, f = s.f, h = s.h;
  TORCH_CHECK(rows > 0, "shared_softmax_core: rows must be positive");
  check_shape(heads, {s.b, n, h, f}, "heads");
  const std::vector<float> scaled = scaled_weight(norm_weight, output_scale, f);
  const float* weight = scaled.empty() ? nullptr : scaled.data();
  const float lambda = static_cast<float>(lam), epsilon = static_cast<float>(eps);
  const int64_t tiles = (n + rows - 1) / rows, tasks = pairs * tiles;
  const int64_t most = std::min(rows, n);
#pragma omp parallel num_threads(threads())
  {
    std::vector<float> tile(2 * most * m), sums(2 * most);
#pragma omp for schedule(static)
    for (int64_t task = 0; task < tasks; ++task) {
      const int64_t p = task / tiles, r0 = (task % tiles) * rows, r = std::min(rows, n - r0);
      tile_weights(q, k, mask, causal, static_cast<float>(scale), p, r0, r, h, tile.data(),
                   sums.data(), nullptr);
      for (int64_t i = 0; i < r; ++i) {  // P2 − λ·P1, in place of P2's unnormalised weights
        float* w2 = tile.data() + i * m;
        const float* w1 = tile.data() + (r + i) * m;
        const Vec c2(1.f / sums[i]), c1(-lambda / sums[r + i]);
        int64_t j = 0;
        for (; j + Vec::size() <= m; j += Vec::size()) {
          at::vec::fmadd(Vec::loadu(w1 + j), c1, Vec::loadu(w2 + j) * c2).store(w2 + j);
        }
        for (; j < m; ++j) w2[j] = w2[j] / sums[i] - lambda / sums[r + i] * w1[j];
      }
      const Rows values = pair_rows(v, p, h), out = pair_rows(heads, p, h);
      gemm(false, false, r, f, m, 1.f, tile.data(), m, values.base, values.step, 0.f,
           out.row(r0), out.step);
      if (weight == nullptr) continue;
      for (int64_t i = r0; i < r0 + r; ++i) {  // RMSNorm over the f channels
        float* head = out.row(i);
        const float inv = 1.f / std::sqrt(dot(head, head, f) / static_cast<float>(f) + epsilon);
        const Vec inv_vec(inv);
        int64_t c = 0;
        for (; c + Vec::size() <= f; c += Vec::size()) {
          (Vec::loadu(head + c) * inv_vec * Vec::loadu(weight + c)).store(head + c);
        }
        for (; c < f; ++c) head[c] = head[c] * inv * weight[c];
      }
    }
  }
}

// ---------------------------------------------------------------- backward

// The gradients of q, k, v (written in their token-major layouts) and each pair's parts of the
// gradients of λ (grad_lam (P)) and of the norm's weight (grad_weight (P, f), before its output
// scale), from the head outputs' gradient grad_heads (b, n, h, f). alpha, beta (P, n): the CMRR
// term's row coefficients, ∂/∂D = α·D and ∂/∂C = β·C (absent without CMRR). Threads take whole
// pairs, so that each accumulates its pairs' gradients of k and v alone.
void backward(const Tensor& q, const Tensor& k, const Tensor& v,
              const std::optional<Tensor>& mask, bool causal, int64_t rows, double scale,
              double lam, const std::optional<Tensor>& norm_weight, double output_scale,
              const Tensor& maps,
              const Tensor& neg_lse, const Tensor& inv_rms, const Tensor& grad_heads,
              const std::optional<Tensor>& alpha, const std::optional<Tensor>& beta,
              const Tensor& grad_q, const Tensor& grad_k, const Tensor& grad_v,
              const Tensor& grad_lam, const Tensor& grad_weight) {
  const Shapes s = check_inputs(q, k, v, mask);
  const int64_t pairs = s.pairs(), n = s.n, m = s.m, e = s.e, f = s.f, h = s.h;
  TORCH_CHECK(rows > 0, "shared_softmax_core: rows must be positive");
  check_contiguous(maps, {pairs, 2, n, f}, "maps");
  check_contiguous(neg_lse, {pairs, 2, n}, "neg_lse");
  check_contiguous(inv_rms, {pairs, n}, "inv_rms");
  check_shape(grad_heads, {s.b, n, h, f}, "grad_heads");
  check_shape(grad_q, q.sizes(), "grad_q");
  check_shape(grad_k, k.sizes(), "grad_k");
  check_shape(grad_v, v.sizes(), "grad_v");
  check_contiguous(grad_lam, {pairs}, "grad_lam");
  check_contiguous(grad_weight, {pairs, f}, "grad_weight");
  TORCH_CHECK(alpha.has_value() == beta.has_value(),
              "shared_softmax_core: alpha and beta come together");
  if (alpha.has_value()) {
    check_contiguous(*alpha, {pairs, n}, "alpha");
    check_contiguous(*beta, {pairs, n}, "beta");
  }
  const std::vector<float> scaled = scaled_weight(norm_weight, output_scale, f);
  const float* weight = scaled.empty() ? nullptr : scaled.data();
  const float lambda = static_cast<float>(lam), factor = static_cast<float>(scale);
  const int64_t most = std::min(rows, n);
#pragma omp parallel num_threads(threads())
  {
    // Both maps' rows of a tile: maps and score gradients (2r, m), output gradients (2r, f).
    std::vector<float> probs(2 * most * m), grads(2 * most * m);
    std::vector<float> grad_maps(2 * most * f), neg_dot(2 * most), u(f);
#pragma omp for schedule(static)
    for (int64_t p = 0; p < pairs; ++p) {
      const Rows values = pair_rows(v, p, h), gv = pair_rows(grad_v, p, h);
      const Rows go_rows = pair_rows(grad_heads, p, h);
      for (int64_t j = 0; j < m; ++j) std::memset(gv.row(j), 0, f * sizeof(float));
      for (int64_t t = 0; t < 2; ++t) {
        const Rows gk = map_rows(grad_k, p, t, h);
        for (int64_t j = 0; j < m; ++j) std::memset(gk.row(j), 0, e * sizeof(float));
      }
      float lam_part = 0.f;
      float* weight_part = grad_weight.data_ptr<float>() + p * f;
      std::fill(weight_part, weight_part + f, 0.f);
      for (int64_t r0 = 0; r0 < n; r0 += rows) {
        const int64_t r = std::min(rows, n - r0);
        // The maps' output gradients of the tile's rows: dA2 = dD + dC/2, dA1 = −λ·dD + dC/2.
        for (int64_t i = 0; i < r; ++i) {
          const int64_t row = r0 + i;
          const float* a2 = maps.data_ptr<float>() + ((p * 2) * n + row) * f;
          const float* a1 = a2 + n * f;
          const float* go = go_rows.row(row);
          float* g2 = grad_maps.data() + i * f;
          float* g1 = grad_maps.data() + (r + i) * f;
          const float inv = weight != nullptr ? inv_rms.data_ptr<float>()[p * n + row] : 1.f;
          const float a_coef = alpha.has_value() ? alpha->data_ptr<float>()[p * n + row] : 0.f;
          const float b_coef = beta.has_value() ? beta->data_ptr<float>()[p * n + row] : 0.f;
          const Vec lam_vec(lambda), inv_vec(inv), a_vec(a_coef), half_b(0.5f * b_coef);
          const Vec half(0.5f), minus_lam(-lambda);
          const int64_t width = Vec::size(), full = f - f % width;
          // Through the norm, dD = inv·(u − N·mean(u ∘ N)), N = D·inv, u = w ∘ dY.
          float mean_un = 0.f;
          if (weight != nullptr) {
            Vec acc(0.f);
            for (int64_t c = 0; c < full; c += width) {
              const Vec normed = (Vec::loadu(a2 + c) - lam_vec * Vec::loadu(a1 + c)) * inv_vec;
              const Vec g = Vec::loadu(go + c), uc = g * Vec::loadu(weight + c);
              at::vec::fmadd(g, normed, Vec::loadu(weight_part + c)).store(weight_part + c);
              uc.store(u.data() + c);
              acc = at::vec::fmadd(uc, normed, acc);
            }
            mean_un = at::vec::vec_reduce_all<float>([](Vec& x, Vec& y) { return x + y; }, acc);
            for (int64_t c = full; c < f; ++c) {
              const float normed = (a2[c] - lambda * a1[c]) * inv;
              weight_part[c] += go[c] * normed;
              u[c] = go[c] * weight[c];
              mean_un += u[c] * normed;
            }
            mean_un /= static_cast<float>(f);
          } else {
            std::memcpy(u.data(), go, f * sizeof(float));
          }
          const Vec mean_vec(mean_un * inv);
          Vec lam_acc(0.f), dot2_acc(0.f), dot1_acc(0.f);
          for (int64_t c = 0; c < full; c += width) {
            const Vec x2 = Vec::loadu(a2 + c), x1 = Vec::loadu(a1 + c);
            const Vec d = x2 - lam_vec * x1;
            const Vec uc = Vec::loadu(u.data() + c);
            Vec grad_d = weight != nullptr ? inv_vec * (uc - d * mean_vec) : uc;
            grad_d = at::vec::fmadd(a_vec, d, grad_d);
            const Vec half_grad_c = half_b * (x1 + x2) * half;  // (β·C)/2
            lam_acc = at::vec::fmadd(grad_d, x1, lam_acc);
            const Vec y2 = grad_d + half_grad_c, y1 = at::vec::fmadd(minus_lam, grad_d, half_grad_c);
            y2.store(g2 + c);
            y1.store(g1 + c);
            dot2_acc = at::vec::fmadd(y2, x2, dot2_acc);
            dot1_acc = at::vec::fmadd(y1, x1, dot1_acc);
          }
          auto sum = [](Vec& x, Vec& y) { return x + y; };
          float lam_row = -at::vec::vec_reduce_all<float>(sum, lam_acc);
          float dot2 = at::vec::vec_reduce_all<float>(sum, dot2_acc);
          float dot1 = at::vec::vec_reduce_all<float>(sum, dot1_acc);
          for (int64_t c = full; c < f; ++c) {
            const float d = a2[c] - lambda * a1[c];
            float grad_d = weight != nullptr ? inv * (u[c] - d * inv * mean_un) : u[c];
            grad_d += a_coef * d;
            const float grad_c = b_coef * 0.5f * (a1[c] + a2[c]);  // β·C
            lam_row -= grad_d * a1[c];
            g2[c] = grad_d + 0.5f * grad_c;
            g1[c] = -lambda * grad_d + 0.5f * grad_c;
            dot2 += g2[c] * a2[c];
            dot1 += g1[c] * a1[c];
          }
          lam_part += lam_row;
          neg_dot[i] = -dot2;
          neg_dot[r + i] = -dot1;
        }
        for (int64_t t = 0; t < 2; ++t) {  // the maps, recomputed
          const Rows queries = map_rows(q, p, t, h), keys = map_rows(k, p, t, h);
          float* pr = probs.data() + t * r * m;
          gemm(false, true, r, m, e, factor, queries.row(r0), queries.step, keys.base,
               keys.step, 0.f, pr, m);
          mask_scores(pr, r, m, mask, p, t, r0, causal);
        }
        // dP of both maps at once: the pair's value is shared.
        gemm(false, true, 2 * r, m, f, 1.f, grad_maps.data(), f, values.base, values.step, 0.f,
             grads.data(), m);
        for (int64_t t = 0; t < 2; ++t) {
          const float* lse = neg_lse.data_ptr<float>() + (p * 2 + t) * n + r0;
          for (int64_t i = 0; i < r; ++i) {
            const int64_t at = (t * r + i) * m;
            probs_and_score_grads(probs.data() + at, grads.data() + at, m, lse[i],
                                  neg_dot[t * r + i]);
          }
        }
        for (int64_t t = 0; t < 2; ++t) {
          const Rows queries = map_rows(q, p, t, h), keys = map_rows(k, p, t, h);
          const Rows gq = map_rows(grad_q, p, t, h), gk = map_rows(grad_k, p, t, h);
          const float* gr = grads.data() + t * r * m;
          gemm(false, false, r, e, m, factor, gr, m, keys.base, keys.step, 0.f, gq.row(r0),
               gq.step);
          gemm(true, false, m, e, r, factor, gr, m, queries.row(r0), queries.step, 1.f,
               gk.base, gk.step);
        }
        // v is shared by both maps of the pair: dv = Σ over both maps and rows of Pᵀ·dA.
        gemm(true, false, m, f, 2 * r, 1.f, probs.data(), m, grad_maps.data(), f, 1.f, gv.base,
             gv.step);
      }
      grad_lam.data_ptr<float>()[p] = lam_part;
    }
  }
}

}  // namespace

TORCH_LIBRARY(ampattention_shared_softmax, library) {
  library.def(
      "forward(Tensor q, Tensor k, Tensor v, Tensor? mask, bool causal, int rows, float scale, "
      "float lam, Tensor? norm_weight, float output_scale, float eps, Tensor(a!) maps, "
      "Tensor(b!) neg_lse, "
      "Tensor(c!) heads, Tensor(d!) diff_norm, Tensor(e!) cm_norm, Tensor(f!) inv_rms) -> ()");
  library.def(
      "forward_inference(Tensor q, Tensor k, Tensor v, Tensor? mask, bool causal, int rows, "
      "float scale, float lam, Tensor? norm_weight, float output_scale, float eps, "
      "Tensor(a!) heads) -> ()");
  library.def(
      "backward(Tensor q, Tensor k, Tensor v, Tensor? mask, bool causal, int rows, float scale, "
      "float lam, Tensor? norm_weight, float output_scale, Tensor maps, Tensor neg_lse, "
      "Tensor inv_rms, "
      "Tensor grad_heads, Tensor? alpha, Tensor? beta, Tensor(a!) grad_q, Tensor(b!) grad_k, "
      "Tensor(c!) grad_v, Tensor(d!) grad_lam, Tensor(e!) grad_weight) -> ()");
}

TORCH_LIBRARY_IMPL(ampattention_shared_softmax, CPU, library) {
  library.impl("forward", &forward);
  library.impl("forward_inference", &forward_inference);
  library.impl("backward", &backward);
}
