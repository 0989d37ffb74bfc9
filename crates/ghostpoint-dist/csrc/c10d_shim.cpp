// The few c10d calls ghostpoint's data parallelism needs, as a C ABI over libtorch's own
// TCPStore and ProcessGroupGloo (both live in libtorch_cpu.so; this file only declares and calls).
// Tensors cross as the `at::Tensor*` that tch's `Tensor::as_mut_ptr` hands out. Every entry point
// catches C++ exceptions and returns a nonzero code, the message kept for `gp_last_error`.
#include <torch/csrc/distributed/c10d/PrefixStore.hpp>
#include <torch/csrc/distributed/c10d/ProcessGroupGloo.hpp>
#include <torch/csrc/distributed/c10d/TCPStore.hpp>

#include <torch/csrc/autograd/custom_function.h>
#include <torch/csrc/autograd/function_hook.h>
#include <torch/csrc/autograd/variable.h>

#include <algorithm>
#include <chrono>
#include <memory>
#include <string>
#include <vector>

namespace {
thread_local std::string last_error;

template <typename F>
int guarded(F&& f) {
  try {
    f();
    return 0;
  } catch (const std::exception& e) {
    last_error = e.what();
  } catch (...) {
    last_error = "unknown C++ exception";
  }
  return 1;
}
}  // namespace

struct gp_store {
  c10::intrusive_ptr<c10d::Store> store;
};
struct gp_group {
  c10::intrusive_ptr<c10d::ProcessGroupGloo> pg;
  std::chrono::milliseconds timeout;
};

namespace {
// The sum over ranks as an autograd function (torch.distributed.nn's all_reduce): the gradient of
// every rank's input is the sum over ranks of the gradients of the output, another all-reduce, so
// the backward must reach it on every rank in the same order (as the forward did).
struct AllReduceSum : public torch::autograd::Function<AllReduceSum> {
  static at::Tensor forward(torch::autograd::AutogradContext* ctx, const at::Tensor& x, int64_t group) {
    ctx->saved_data["group"] = group;
    auto* g = reinterpret_cast<gp_group*>(group);
    std::vector<at::Tensor> ts{x.detach().contiguous().clone()};
    c10d::AllreduceOptions o;
    o.reduceOp = c10d::ReduceOp::SUM;
    g->pg->allreduce(ts, o)->wait(g->timeout);
    return ts[0];
  }
  static torch::autograd::variable_list backward(torch::autograd::AutogradContext* ctx,
                                                 torch::autograd::variable_list grads) {
    auto* g = reinterpret_cast<gp_group*>(ctx->saved_data["group"].toInt());
    std::vector<at::Tensor> ts{grads[0].contiguous().clone()};
    c10d::AllreduceOptions o;
    o.reduceOp = c10d::ReduceOp::SUM;
    g->pg->allreduce(ts, o)->wait(g->timeout);
    return {ts[0], at::Tensor()};
  }
};
}  // namespace


// The gradient average over ranks overlapped with the backward, as DDP's Reducer does it: a hook
// after each parameter's gradient accumulation marks it ready; when every parameter of a bucket is
// ready and all earlier buckets are launched, the bucket (its gradients flattened to CPU float, then
// one flag a parameter: 1 if this rank has a gradient) starts an asynchronous all-reduce, which Gloo's
// thread runs while the backward goes on. Buckets launch in bucket order on every rank whatever the
// order the gradients arrive in, so the collectives always pair up. Only an armed backward (the last
// micro-batch of an optimizer step) reduces. `finish` launches what is left (parameters without a
// gradient this backward take their accumulated gradient, or zeros with flag 0), waits, divides by the
// world size and writes the averages back; a parameter that no rank has a gradient for keeps none.
// The first step's buckets follow the reverse parameter order; after it, rank 0's observed arrival
// order is broadcast and the buckets are rebuilt on it (DDP's rebuild after the first iteration).
struct gp_reducer {
  gp_group* g;
  std::vector<at::Tensor> params;
  int64_t cap;  // bucket size in elements (a single larger parameter gets its own bucket)
  std::vector<std::vector<int64_t>> buckets;
  std::vector<int64_t> bucket_of;
  std::vector<int64_t> pending;
  std::vector<char> fired;
  std::vector<at::Tensor> flat;
  std::vector<c10::intrusive_ptr<c10d::Work>> work;
  std::vector<int64_t> arrival;
  size_t next = 0;
  bool armed = false;
  bool rebuilt = false;
  int64_t early = 0;  // buckets launched from a hook (during the backward) in the last finish
  std::string error;  // a failure inside a hook, reported by finish

  void build(const std::vector<int64_t>& order) {
    buckets.clear();
    bucket_of.assign(params.size(), 0);
    int64_t numel = 0;
    for (int64_t i : order) {
      int64_t n = params[i].numel();
      if (buckets.empty() || (numel + n > cap && !buckets.back().empty())) {
        buckets.emplace_back();
        numel = 0;
      }
      buckets.back().push_back(i);
      bucket_of[i] = static_cast<int64_t>(buckets.size()) - 1;
      numel += n;
    }
  }

  void reset() {
    pending.assign(buckets.size(), 0);
    for (size_t b = 0; b < buckets.size(); ++b) pending[b] = static_cast<int64_t>(buckets[b].size());
    fired.assign(params.size(), 0);
    flat.assign(buckets.size(), at::Tensor());
    work.assign(buckets.size(), c10::intrusive_ptr<c10d::Work>());
    next = 0;
    early = 0;
  }

  void launch(size_t b) {
    std::vector<at::Tensor> parts;
    const auto& idx = buckets[b];
    auto flags = at::zeros({static_cast<int64_t>(idx.size())}, at::kFloat);
    auto* f = flags.data_ptr<float>();
    for (size_t k = 0; k < idx.size(); ++k) {
      const auto& p = params[idx[k]];
      const auto& grad = p.grad();
      if (grad.defined()) {
        parts.push_back(grad.detach().to(at::kCPU, at::kFloat).flatten());
        f[k] = 1.0f;
      } else {
        parts.push_back(at::zeros({p.numel()}, at::kFloat));
      }
    }
    parts.push_back(flags);
    flat[b] = at::cat(parts, 0);
    std::vector<at::Tensor> ts{flat[b]};
    c10d::AllreduceOptions o;
    o.reduceOp = c10d::ReduceOp::SUM;
    work[b] = g->pg->allreduce(ts, o);
  }

  void ready(int64_t i) {
    if (!armed || fired[i]) return;
    fired[i] = 1;
    if (!rebuilt) arrival.push_back(i);
    pending[bucket_of[i]] -= 1;
    try {
      while (next < buckets.size() && pending[next] == 0) {
        launch(next++);
        early += 1;
      }
    } catch (const std::exception& e) {
      if (error.empty()) error = e.what();
    }
  }

  void finish() {
    armed = false;
    while (next < buckets.size()) launch(next++);
    double w = static_cast<double>(g->pg->getSize());
    for (size_t b = 0; b < buckets.size(); ++b) {
      work[b]->wait(g->timeout);
      auto avg = flat[b] / w;
      const auto& idx = buckets[b];
      int64_t off = 0, total = avg.numel() - static_cast<int64_t>(idx.size());
      for (size_t k = 0; k < idx.size(); ++k) {
        auto& p = params[idx[k]];
        int64_t n = p.numel();
        auto part = avg.narrow(0, off, n).view(p.sizes());
        off += n;
        if (p.grad().defined()) {
          p.mutable_grad().copy_(part);
        } else if (avg[total + static_cast<int64_t>(k)].item<float>() > 0.0f) {
          p.mutable_grad() = part.to(p.device(), p.scalar_type()).clone();
        }
      }
    }
    if (!rebuilt) rebuild();
    reset();
  }

  // Rank 0's arrival order (then the parameters that never arrived, in index order) on every rank.
  void rebuild() {
    std::vector<char> seen(params.size(), 0);
    std::vector<int64_t> order;
    for (int64_t i : arrival) {
      if (!seen[i]) order.push_back(i), seen[i] = 1;
    }
    for (size_t i = 0; i < params.size(); ++i) {
      if (!seen[i]) order.push_back(static_cast<int64_t>(i));
    }
    auto t = at::empty({static_cast<int64_t>(order.size())}, at::kLong);
    std::copy(order.begin(), order.end(), t.data_ptr<int64_t>());
    std::vector<at::Tensor> ts{t};
    c10d::BroadcastOptions o;
    o.rootRank = 0;
    g->pg->broadcast(ts, o)->wait(g->timeout);
    auto* d = t.data_ptr<int64_t>();
    build(std::vector<int64_t>(d, d + order.size()));
    arrival.clear();
    rebuilt = true;
  }
};

namespace {
struct ReadyHook : public torch::autograd::PostAccumulateGradHook {
  gp_reducer* r;
  int64_t i;
  ReadyHook(gp_reducer* r, int64_t i) : r(r), i(i) {}
  void operator()(const torch::autograd::Variable&) override { r->ready(i); }
};
}  // namespace

extern "C" {

const char* gp_last_error() { return last_error.c_str(); }

// A TCPStore at host:port (`is_server`: this process hosts it, waiting for `world` clients),
// seen through `prefix` so that keys of other users of the same store (torchrun's agent) never clash.
int gp_store_new(const char* host, uint16_t port, int world, bool is_server, int64_t timeout_ms, const char* prefix,
                 gp_store** out) {
  return guarded([&] {
    c10d::TCPStoreOptions o;
    o.port = port;
    o.isServer = is_server;
    o.numWorkers = static_cast<std::size_t>(world);
    o.waitWorkers = true;  // clients announce themselves; the server waits for all `world`
    o.timeout = std::chrono::milliseconds(timeout_ms);
    auto tcp = c10::make_intrusive<c10d::TCPStore>(std::string(host), o);
    c10::intrusive_ptr<c10d::Store> base = tcp;
    *out = new gp_store{c10::make_intrusive<c10d::PrefixStore>(std::string(prefix), base)};
  });
}

void gp_store_free(gp_store* s) { delete s; }

// A Gloo process group over `store` with one TCP device: on network interface `iface` when given
// (as GLOO_SOCKET_IFNAME), else bound to `hostname` when given, else c10d's default (this
// machine's hostname, falling back to loopback).
int gp_group_new(gp_store* s, int rank, int size, int64_t timeout_ms, const char* iface, const char* hostname,
                 gp_group** out) {
  return guarded([&] {
    auto timeout = std::chrono::milliseconds(timeout_ms);
    auto opts = c10d::ProcessGroupGloo::Options::create(timeout);
    using PG = c10d::ProcessGroupGloo;
    opts->devices.push_back(iface      ? PG::createDeviceForInterface(std::string(iface))
                            : hostname ? PG::createDeviceForHostname(std::string(hostname))
                                       : PG::createDefaultDevice());
    opts->threads = 1;
    auto pg = c10::make_intrusive<c10d::ProcessGroupGloo>(s->store, rank, size, opts);
    *out = new gp_group{pg, timeout};
  });
}

void gp_group_free(gp_group* g) { delete g; }

// In place: the sum over ranks (every rank ends with the same values).
int gp_all_reduce_sum(gp_group* g, at::Tensor* t) {
  return guarded([&] {
    std::vector<at::Tensor> ts{*t};
    c10d::AllreduceOptions o;
    o.reduceOp = c10d::ReduceOp::SUM;
    g->pg->allreduce(ts, o)->wait(g->timeout);
  });
}

// `*out` (a new tensor, owned by the caller as tch owns its tensors) is the sum over ranks of `in`,
// differentiable: its backward all-reduces the incoming gradient.
int gp_all_reduce_sum_autograd(gp_group* g, at::Tensor* in, at::Tensor** out) {
  return guarded([&] { *out = new at::Tensor(AllReduceSum::apply(*in, reinterpret_cast<int64_t>(g))); });
}

// In place: rank `root`'s values on every rank.
int gp_broadcast(gp_group* g, at::Tensor* t, int root) {
  return guarded([&] {
    std::vector<at::Tensor> ts{*t};
    c10d::BroadcastOptions o;
    o.rootRank = root;
    g->pg->broadcast(ts, o)->wait(g->timeout);
  });
}

// `out` (world × the shape of `in`, preallocated) gets every rank's `in`, in rank order.
int gp_all_gather(gp_group* g, at::Tensor* in, at::Tensor* out) {
  return guarded([&] {
    int n = g->pg->getSize();
    TORCH_CHECK(out->size(0) == n, "all_gather: out has ", out->size(0), " rows for ", n, " ranks");
    std::vector<std::vector<at::Tensor>> outs(1);
    for (int r = 0; r < n; ++r) outs[0].push_back(out->select(0, r));
    std::vector<at::Tensor> ins{*in};
    g->pg->allgather(outs, ins)->wait(g->timeout);
  });
}

int gp_barrier(gp_group* g) {
  return guarded([&] { g->pg->barrier(c10d::BarrierOptions())->wait(g->timeout); });
}

// A reducer over `n` parameters (the caller's order; the reducer keeps its own references and
// installs a post-accumulation hook on each), buckets of at most `bucket_numel` elements.
int gp_reducer_new(gp_group* g, at::Tensor** params, int64_t n, int64_t bucket_numel, gp_reducer** out) {
  return guarded([&] {
    auto r = std::make_unique<gp_reducer>();
    r->g = g;
    r->cap = std::max<int64_t>(bucket_numel, 1);
    for (int64_t i = 0; i < n; ++i) {
      TORCH_CHECK(params[i]->requires_grad() && params[i]->is_leaf(), "reducer: parameter ", i, " is not a trainable leaf tensor");
      r->params.push_back(*params[i]);
    }
    std::vector<int64_t> order;
    for (int64_t i = n - 1; i >= 0; --i) order.push_back(i);
    r->build(order);
    r->reset();
    for (int64_t i = 0; i < n; ++i) {
      TORCH_CHECK(!torch::autograd::impl::post_acc_grad_hooks(r->params[i]), "reducer: parameter ", i, " already has a post-accumulate-grad hook");
      torch::autograd::impl::set_post_acc_grad_hooks(r->params[i], std::make_unique<ReadyHook>(r.get(), i));
    }
    *out = r.release();
  });
}

void gp_reducer_free(gp_reducer* r) {
  if (!r) return;
  for (auto& p : r->params) torch::autograd::impl::set_post_acc_grad_hooks(p, nullptr);
  delete r;
}

// The next backward ends the optimizer step's accumulation: reduce as gradients become ready.
int gp_reducer_arm(gp_reducer* r) {
  return guarded([&] {
    TORCH_CHECK(r->next == 0 && !r->armed, "reducer: armed twice without a finish");
    r->armed = true;
  });
}

// After the armed backward: every bucket reduced and the averages written; `*early` is the number of
// buckets that started during the backward.
int gp_reducer_finish(gp_reducer* r, int64_t* early) {
  return guarded([&] {
    if (!r->error.empty()) {
      auto e = r->error;
      r->error.clear();
      TORCH_CHECK(false, "reducer: a bucket could not start during the backward: ", e);
    }
    int64_t e = r->early;
    r->finish();
    *early = e;
  });
}

}  // extern "C"
