// Fused gather-GEMM-scatter steps of the submanifold sparse convolution on CPU.
//
// Paper: https://arxiv.org/abs/2306.06799 (SparseConvNet backbone). The pure-PyTorch path of
// sb3_pointcloud/common/sparse_conv.py materialises every step's gathered rows and products as tensors and
// scatters them with index_add_; here each thread gathers a block of rows into its own small buffers (in
// cache), multiplies them with one at::mm_out of a fixed shape (so oneDNN builds one kernel per layer, not
// one per batch), and adds the products straight into the fp32 output, converting on the fly.
//
// Within one kernel offset every output row (and every input row) occurs at most once, so the blocks of an
// offset run in parallel without atomics; offsets run one after the other.

#include <torch/extension.h>

#include <ATen/Parallel.h>
#include <c10/util/BFloat16.h>

#include <algorithm>
#include <cstring>
#include <vector>

namespace {

template <typename src_t>
inline void add_rows(float* out, const int64_t* out_idx, const src_t* products, int64_t rows, int64_t channels) {
  for (int64_t r = 0; r < rows; ++r) {
    float* dst = out + out_idx[r] * channels;
    const src_t* src = products + r * channels;
#pragma omp simd
    for (int64_t c = 0; c < channels; ++c) {
      dst[c] += static_cast<float>(src[c]);
    }
  }
}

inline void gather_rows(char* dst, const char* src, const int64_t* idx, int64_t rows, int64_t row_bytes) {
  for (int64_t r = 0; r < rows; ++r) {
    std::memcpy(dst + r * row_bytes, src + idx[r] * row_bytes, row_bytes);
  }
}

void check_pairs(const at::Tensor& a, const at::Tensor& b) {
  TORCH_CHECK(a.device().is_cpu() && b.device().is_cpu(), "pair indices must be CPU tensors");
  TORCH_CHECK(a.scalar_type() == at::kLong && b.scalar_type() == at::kLong, "pair indices must be int64");
  TORCH_CHECK(a.is_contiguous() && b.is_contiguous() && a.numel() == b.numel(), "pair indices must match");
}

}  // namespace

// out[scatter_idx[p]] += feats[gather_idx[p]] @ weight[k] for the pairs p of every segment (k, start, stop).
//
// feats: (V_in, C_in), weight: (K, C_in, C_out), both in the GEMM dtype (fp32 or bf16); out: (V_out, C_out)
// fp32, accumulated in place. block: rows per GEMM (the last block of an offset reuses the full shape;
// its extra rows hold stale, finite data whose products are not added).
void gather_gemm_scatter(const at::Tensor& feats, const at::Tensor& weight, const at::Tensor& gather_idx,
                         const at::Tensor& scatter_idx, const std::vector<int64_t>& segments, at::Tensor& out,
                         int64_t block) {
  check_pairs(gather_idx, scatter_idx);
  TORCH_CHECK(feats.is_contiguous() && weight.is_contiguous() && out.is_contiguous(), "tensors must be contiguous");
  TORCH_CHECK(feats.scalar_type() == weight.scalar_type(), "features and weight must share the GEMM dtype");
  TORCH_CHECK(out.scalar_type() == at::kFloat, "the output accumulates in fp32");
  TORCH_CHECK(feats.size(1) == weight.size(1) && out.size(1) == weight.size(2), "channel mismatch");
  TORCH_CHECK(segments.size() % 3 == 0 && block > 0, "segments are (offset, start, stop) triples");
  const int64_t c_in = feats.size(1), c_out = weight.size(2);
  const int64_t row_bytes = c_in * feats.element_size();
  const char* src = static_cast<const char*>(feats.data_ptr());
  const int64_t* gather = gather_idx.data_ptr<int64_t>();
  const int64_t* scatter = scatter_idx.data_ptr<int64_t>();
  float* dst = out.data_ptr<float>();
  const bool bf16 = feats.scalar_type() == at::kBFloat16;
  TORCH_CHECK(bf16 || feats.scalar_type() == at::kFloat, "the GEMM dtype must be fp32 or bf16");

  for (size_t s = 0; s < segments.size(); s += 3) {
    const int64_t k = segments[s], start = segments[s + 1], stop = segments[s + 2];
    const int64_t n_blocks = (stop - start + block - 1) / block;
    const at::Tensor w = weight.select(0, k);
    at::parallel_for(0, n_blocks, 1, [&](int64_t first, int64_t last) {
      // Below autograd: these are the kernels of a hand-written backward (and worker threads do not
      // inherit the caller's grad mode).
      at::AutoDispatchBelowADInplaceOrView below_autograd;
      at::Tensor rows = at::zeros({block, c_in}, feats.options());
      at::Tensor products = at::empty({block, c_out}, feats.options());
      for (int64_t b = first; b < last; ++b) {
        const int64_t a = start + b * block, n = std::min(block, stop - a);
        gather_rows(static_cast<char*>(rows.data_ptr()), src, gather + a, n, row_bytes);
        at::mm_out(products, rows, w);
        if (bf16) {
          add_rows(dst, scatter + a, products.data_ptr<at::BFloat16>(), n, c_out);
        } else {
          add_rows(dst, scatter + a, products.data_ptr<float>(), n, c_out);
        }
      }
    });
  }
}

// grad_weight[k] += feats[in_idx[p]]^T @ grad[out_idx[p]] over the pairs of every segment.
//
// feats: (V, C_in), grad: (V, C_out), both in the GEMM dtype; grad_weight: (K, C_in, C_out) fp32. Each block's
// product is formed in the GEMM dtype and summed in fp32; the unused rows of a last block are zeroed.
void weight_grad(const at::Tensor& feats, const at::Tensor& grad, const at::Tensor& in_idx, const at::Tensor& out_idx,
                 const std::vector<int64_t>& segments, at::Tensor& grad_weight, int64_t block) {
  check_pairs(in_idx, out_idx);
  TORCH_CHECK(feats.is_contiguous() && grad.is_contiguous() && grad_weight.is_contiguous(), "tensors must be contiguous");
  TORCH_CHECK(feats.scalar_type() == grad.scalar_type(), "features and gradient must share the GEMM dtype");
  TORCH_CHECK(grad_weight.scalar_type() == at::kFloat, "the weight gradient accumulates in fp32");
  const int64_t c_in = feats.size(1), c_out = grad.size(1);
  const int64_t f_bytes = c_in * feats.element_size(), g_bytes = c_out * grad.element_size();
  const char* f_src = static_cast<const char*>(feats.data_ptr());
  const char* g_src = static_cast<const char*>(grad.data_ptr());
  const int64_t* in = in_idx.data_ptr<int64_t>();
  const int64_t* out = out_idx.data_ptr<int64_t>();

  for (size_t s = 0; s < segments.size(); s += 3) {
    const int64_t k = segments[s], start = segments[s + 1], stop = segments[s + 2];
    const int64_t n_blocks = (stop - start + block - 1) / block;
    const int64_t n_threads = std::max<int64_t>(1, std::min<int64_t>(at::get_num_threads(), n_blocks));
    std::vector<at::Tensor> partial(n_threads);
    const int64_t per_thread = (n_blocks + n_threads - 1) / n_threads;
    at::parallel_for(0, n_threads, 1, [&](int64_t t0, int64_t t1) {
      at::AutoDispatchBelowADInplaceOrView below_autograd;
      at::Tensor f_rows = at::zeros({block, c_in}, feats.options());
      at::Tensor g_rows = at::zeros({block, c_out}, grad.options());
      at::Tensor product = at::empty({c_in, c_out}, grad.options());
      for (int64_t t = t0; t < t1; ++t) {
        at::Tensor sum = at::zeros({c_in, c_out}, grad_weight.options());
        for (int64_t b = t * per_thread; b < std::min(n_blocks, (t + 1) * per_thread); ++b) {
          const int64_t a = start + b * block, n = std::min(block, stop - a);
          gather_rows(static_cast<char*>(f_rows.data_ptr()), f_src, in + a, n, f_bytes);
          gather_rows(static_cast<char*>(g_rows.data_ptr()), g_src, out + a, n, g_bytes);
          if (n < block) {
            g_rows.narrow(0, n, block - n).zero_();
          }
          at::mm_out(product, f_rows.t(), g_rows);
          sum.add_(product);
        }
        partial[t] = sum;
      }
    });
    at::AutoDispatchBelowADInplaceOrView below_autograd;
    at::Tensor target = grad_weight.select(0, k);
    for (const auto& p : partial) {
      target.add_(p);
    }
  }
}

PYBIND11_MODULE(TORCH_EXTENSION_NAME, m) {
  m.def("gather_gemm_scatter", &gather_gemm_scatter, "out[scatter] += feats[gather] @ weight[k], per offset");
  m.def("weight_grad", &weight_grad, "grad_weight[k] += feats[in]^T @ grad[out], per offset");
}
