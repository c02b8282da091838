// The shared-softmax kernel's core on the CPU, compiled on first use by native_core.py.
//
// What it computes is what shared_softmax.py's eager blocks compute, for every pair at once:
// each map's softmax over the keys, once, times the pair's full-width value (forward), and
// the gradients of q, k and v from the maps' output gradients (backward, FlashAttention's
// scheme: the maps are recomputed from the saved log-sum-exp). The norm, the CMRR term and
// the map-output gradients stay in Python; they are O(n·f), this is O(n·m).
//
// Why compiled: in eager PyTorch every elementwise pass over a block of the maps is a separate
// call that streams the block through memory, and both cores work on every call. Here each
// thread takes its own (pair, query tile) tasks, a tile of the maps stays in that core's
// cache from its q·kᵀ product to its value product, and the softmax's passes are fused loops.
// The products themselves are ATen's (BLAS), single-threaded inside the parallel region.
//
// Axes: P pairs (batch × pairs flattened), t the two maps of a pair, n queries, m keys, r the
// query rows of a tile, e the q/k width, f the value width (2e).
// Layouts (inner stride 1, otherwise any strides): q (P, 2, n, e) already scaled by the
// softmax scale, k (P, 2, m, e), v (P, m, f), mask (P, 2|1, n|1, m) additive or absent,
// neg_lse (P, 2, n, 1) = −log Σ_j exp(s_ij), maps (P, 2, n, f) the normalised map outputs.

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
#include <torch/library.h>

#include <algorithm>
#include <cmath>
#include <limits>
#include <vector>

namespace {

using at::Tensor;
using Vec = at::vec::Vectorized<float>;

constexpr float kMinusInf = -std::numeric_limits<float>::infinity();

// Adds the mask's rows [r0, r0 + r) of map t of pair p to the scores tile s (r, m), and sets
// the future keys j > i of a causal mask (query i attends keys 0..i) to −inf.
void mask_scores(Tensor& s, const std::optional<Tensor>& mask, int64_t p, int64_t t, int64_t r0,
                 bool causal) {
  const int64_t r = s.size(0), m = s.size(1);
  if (mask.has_value()) {
    Tensor rows = mask->select(0, p).select(0, mask->size(1) == 1 ? 0 : t);  // (n|1, m)
    s.add_(rows.size(0) == 1 ? rows : rows.narrow(0, r0, r));
  }
  if (causal) {
    float* data = s.data_ptr<float>();
    for (int64_t i = 0; i < r; ++i) {
      std::fill(data + i * m + std::min(m, r0 + i + 1), data + (i + 1) * m, kMinusInf);
    }
  }
}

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
    Vec x = (Vec::loadu(row + j) - shift_vec).exp();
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
    Vec probs = (Vec::loadu(scores + j) + lse_vec).exp();
    probs.store(scores + j);
    ((Vec::loadu(grads + j) + dot_vec) * probs).store(grads + j);
  }
  for (; j < m; ++j) {
    scores[j] = std::exp(scores[j] + neg_lse);
    grads[j] = (grads[j] + neg_dot) * scores[j];
  }
}

void check_inputs(const Tensor& q, const Tensor& k, const Tensor& v,
                  const std::optional<Tensor>& mask) {
  for (const Tensor* x : {&q, &k, &v}) {
    TORCH_CHECK(x->device().is_cpu() && x->scalar_type() == at::kFloat,
                "shared_softmax_core: float32 CPU tensors only");
    TORCH_CHECK(x->stride(-1) == 1, "shared_softmax_core: the last dimension must be dense");
  }
  TORCH_CHECK(q.dim() == 4 && k.dim() == 4 && v.dim() == 3 && q.size(1) == 2 &&
                  k.size(1) == 2 && q.size(0) == k.size(0) && q.size(0) == v.size(0) &&
                  q.size(3) == k.size(3) && k.size(2) == v.size(1),
              "shared_softmax_core: expected q (P, 2, n, e), k (P, 2, m, e), v (P, m, f)");
  if (mask.has_value()) {
    TORCH_CHECK(mask->dim() == 4 && mask->size(0) == q.size(0) && mask->size(3) == k.size(2) &&
                    mask->scalar_type() == at::kFloat && mask->stride(-1) == 1,
                "shared_softmax_core: expected a float32 mask (P, 2|1, n|1, m)");
  }
}

// Divides row i of out (r, f) by sums[i].
void divide_rows(Tensor& out, const float* sums) {
  const int64_t r = out.size(0), f = out.size(1), stride = out.stride(0);
  float* data = out.data_ptr<float>();
  for (int64_t i = 0; i < r; ++i) {
    const Vec divisor(sums[i]);
    float* row = data + i * stride;
    int64_t c = 0;
    for (; c + Vec::size() <= f; c += Vec::size()) (Vec::loadu(row + c) / divisor).store(row + c);
    for (; c < f; ++c) row[c] /= sums[i];
  }
}

// maps[p, t] = softmax(q[p, t]·k[p, t]ᵀ + mask)·v[p]; neg_lse[p, t] = −log-sum-exp of the rows.
void forward(const Tensor& q, const Tensor& k, const Tensor& v, const std::optional<Tensor>& mask,
             bool causal, int64_t rows, const Tensor& maps, const Tensor& neg_lse) {
  check_inputs(q, k, v, mask);
  const int64_t pairs = q.size(0), n = q.size(2), m = k.size(2), f = v.size(2);
  TORCH_CHECK(rows > 0, "shared_softmax_core: rows must be positive");
  TORCH_CHECK(maps.sizes() == at::IntArrayRef({pairs, 2, n, f}) && maps.stride(-1) == 1,
              "shared_softmax_core: maps must be (P, 2, n, f)");
  TORCH_CHECK(neg_lse.sizes() == at::IntArrayRef({pairs, 2, n, 1}),
              "shared_softmax_core: neg_lse must be (P, 2, n, 1)");
  const int64_t tiles = (n + rows - 1) / rows;
  at::parallel_for(0, pairs * tiles, 1, [&](int64_t begin, int64_t end) {
    // Dispatcher state is per thread: the pool's threads must skip autograd here too.
    at::AutoDispatchBelowADInplaceOrView below_autograd;
    const int64_t most = std::min(rows, n);
    Tensor tile = at::empty({most, m}, q.options());
    std::vector<float> sums(most);
    for (int64_t task = begin; task < end; ++task) {
      const int64_t p = task / tiles, r0 = (task % tiles) * rows, r = std::min(rows, n - r0);
      Tensor scores = tile.narrow(0, 0, r);  // (r, m), dense
      float* weights = scores.data_ptr<float>();
      for (int64_t t = 0; t < 2; ++t) {
        at::mm_out(scores, q[p][t].narrow(0, r0, r), k[p][t].t());
        mask_scores(scores, mask, p, t, r0, causal);
        Tensor lse = neg_lse[p][t];  // (n, 1)
        float* lse_data = lse.data_ptr<float>() + r0 * lse.stride(0);
        for (int64_t i = 0; i < r; ++i) {  // unnormalised weights exp(s − max s), in place
          float* row = weights + i * m;
          const float shift = row_max(row, m);
          sums[i] = exp_shifted_sum(row, m, shift);
          lse_data[i * lse.stride(0)] = -shift - std::log(sums[i]);
        }
        Tensor out = maps[p][t].narrow(0, r0, r);  // (r, f)
        at::mm_out(out, scores, v[p]);
        divide_rows(out, sums.data());  // normalised after the product: r·f divisions, not r·m
      }
    }
  });
}

// From the maps' output gradients grad_maps (P, 2, n, f) and neg_row_dot (P, 2, n, 1) =
// −⟨dA, A⟩ of every row: grad_q (P, 2, n, e) = scale·dS·k, grad_k (P, 2, m, e) = dSᵀ·q,
// grad_v (P, m, f) = Σ_t P_tᵀ·dA_t, written into the given (possibly strided) views. Threads
// take whole pairs, so that each accumulates its pairs' grad_k and grad_v alone.
void backward(const Tensor& q, const Tensor& k, const Tensor& v,
              const std::optional<Tensor>& mask, bool causal, const Tensor& neg_lse,
              const Tensor& grad_maps, const Tensor& neg_row_dot, double scale, int64_t rows,
              const Tensor& grad_q, const Tensor& grad_k, const Tensor& grad_v) {
  check_inputs(q, k, v, mask);
  const int64_t pairs = q.size(0), n = q.size(2), m = k.size(2);
  TORCH_CHECK(rows > 0, "shared_softmax_core: rows must be positive");
  TORCH_CHECK(grad_maps.sizes() == at::IntArrayRef({pairs, 2, n, v.size(2)}) &&
                  neg_lse.sizes() == at::IntArrayRef({pairs, 2, n, 1}) &&
                  neg_row_dot.sizes() == at::IntArrayRef({pairs, 2, n, 1}),
              "shared_softmax_core: grad_maps (P, 2, n, f), neg_lse and neg_row_dot (P, 2, n, 1)");
  TORCH_CHECK(grad_q.sizes() == q.sizes() && grad_k.sizes() == k.sizes() &&
                  grad_v.sizes() == v.sizes(),
              "shared_softmax_core: the gradients must have their inputs' shapes");
  at::parallel_for(0, pairs, 1, [&](int64_t begin, int64_t end) {
    at::AutoDispatchBelowADInplaceOrView below_autograd;
    const int64_t most = std::min(rows, n);
    Tensor probs_tile = at::empty({most, m}, q.options());
    Tensor grads_tile = at::empty({most, m}, q.options());
    for (int64_t p = begin; p < end; ++p) {
      Tensor values_t = v[p].t();  // (f, m)
      Tensor gv = grad_v[p];
      gv.zero_();
      for (int64_t t = 0; t < 2; ++t) grad_k[p][t].zero_();
      for (int64_t r0 = 0; r0 < n; r0 += rows) {
        const int64_t r = std::min(rows, n - r0);
        Tensor probs = probs_tile.narrow(0, 0, r), grads = grads_tile.narrow(0, 0, r);
        for (int64_t t = 0; t < 2; ++t) {
          Tensor queries = q[p][t].narrow(0, r0, r), keys = k[p][t];
          Tensor grad_out = grad_maps[p][t].narrow(0, r0, r);  // (r, f)
          at::mm_out(probs, queries, keys.t());
          mask_scores(probs, mask, p, t, r0, causal);
          at::mm_out(grads, grad_out, values_t);  // dP
          Tensor lse = neg_lse[p][t], dot = neg_row_dot[p][t];
          const float* lse_data = lse.data_ptr<float>() + r0 * lse.stride(0);
          const float* dot_data = dot.data_ptr<float>() + r0 * dot.stride(0);
          float* probs_data = probs.data_ptr<float>();
          float* grads_data = grads.data_ptr<float>();
          for (int64_t i = 0; i < r; ++i) {
            probs_and_score_grads(probs_data + i * m, grads_data + i * m, m,
                                  lse_data[i * lse.stride(0)], dot_data[i * dot.stride(0)]);
          }
          Tensor gq = grad_q[p][t].narrow(0, r0, r);
          at::addmm_out(gq, gq, grads, keys, /*beta=*/0.0, /*alpha=*/scale);
          grad_k[p][t].addmm_(grads.t(), queries);
          gv.addmm_(probs.t(), grad_out);  // v is shared by both maps of the pair
        }
      }
    }
  });
}

}  // namespace

TORCH_LIBRARY(ampattention_shared_softmax, library) {
  library.def(
      "forward(Tensor q, Tensor k, Tensor v, Tensor? mask, bool causal, int rows, "
      "Tensor(a!) maps, Tensor(b!) neg_lse) -> ()");
  library.def(
      "backward(Tensor q, Tensor k, Tensor v, Tensor? mask, bool causal, Tensor neg_lse, "
      "Tensor grad_maps, Tensor neg_row_dot, float scale, int rows, Tensor(a!) grad_q, "
      "Tensor(b!) grad_k, Tensor(c!) grad_v) -> ()");
}

TORCH_LIBRARY_IMPL(ampattention_shared_softmax, CPU, library) {
  library.impl("forward", &forward);
  library.impl("backward", &backward);
}
