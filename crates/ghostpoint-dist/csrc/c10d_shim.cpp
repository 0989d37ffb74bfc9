// The few c10d calls ghostpoint's data parallelism needs, as a C ABI over libtorch's own
// TCPStore and ProcessGroupGloo (both live in libtorch_cpu.so; this file only declares and calls).
// Tensors cross as the `at::Tensor*` that tch's `Tensor::as_mut_ptr` hands out. Every entry point
// catches C++ exceptions and returns a nonzero code, the message kept for `gp_last_error`.
#include <torch/csrc/distributed/c10d/PrefixStore.hpp>
#include <torch/csrc/distributed/c10d/ProcessGroupGloo.hpp>
#include <torch/csrc/distributed/c10d/TCPStore.hpp>

#include <torch/csrc/autograd/custom_function.h>

#include <chrono>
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

}  // extern "C"
