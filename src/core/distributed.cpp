#include "src/core/distributed.h"

#include <ATen/ATen.h>

#include <cerrno>
#include <cstdio>
#include <cstdlib>
#include <exception>

#include "src/core/check.h"
#include "src/core/processes.h"

#include <netinet/in.h>
#include <sys/socket.h>
#include <unistd.h>

#ifdef DND_HAVE_C10D_GLOO
#include <torch/csrc/distributed/c10d/ProcessGroupGloo.hpp>
#include <torch/csrc/distributed/c10d/TCPStore.hpp>
#endif

namespace dnd {
namespace {

// The integer in environment variable `name`, or `fallback` when it is unset or empty.
int64_t integer_variable(const char* name, int64_t fallback) {
  const char* text = std::getenv(name);
  if (text == nullptr || *text == '\0') return fallback;
  char* end = nullptr;
  errno = 0;
  const long long value = std::strtoll(text, &end, 10);
  DND_CHECK(end != text && *end == '\0' && errno == 0, "environment variable ", name, "='", text,
            "' is not an integer (torchrun and srun set it; unset it to train in one process)");
  return value;
}

}  // namespace

DistributedEnvironment distributed_environment() {
  DistributedEnvironment e;
  e.world_size = integer_variable("WORLD_SIZE", 1);
  e.rank = integer_variable("RANK", 0);
  e.local_rank = integer_variable("LOCAL_RANK", e.rank);
  e.master_port = integer_variable("MASTER_PORT", e.master_port);
  if (const char* addr = std::getenv("MASTER_ADDR"); addr != nullptr && *addr != '\0') e.master_addr = addr;
  DND_CHECK(e.world_size >= 1 && e.world_size <= 65536, "environment variable WORLD_SIZE=", e.world_size,
            " must be 1..65536");
  DND_CHECK(e.rank >= 0 && e.rank < e.world_size, "environment variable RANK=", e.rank,
            " must be in [0, WORLD_SIZE=", e.world_size, ")");
  DND_CHECK(e.local_rank >= 0 && e.local_rank < e.world_size,
            "environment variable LOCAL_RANK=", e.local_rank, " must be in [0, WORLD_SIZE=", e.world_size,
            ")");
  DND_CHECK(e.master_port >= 1 && e.master_port <= 65535, "environment variable MASTER_PORT=", e.master_port,
            " must be a port, 1..65535");
  return e;
}

int free_local_port() {
  const int fd = socket(AF_INET, SOCK_STREAM, 0);
  DND_CHECK(fd >= 0, "--nproc: cannot open a socket to find a free port");
  sockaddr_in address{};
  address.sin_family = AF_INET;
  address.sin_addr.s_addr = htonl(INADDR_LOOPBACK);
  address.sin_port = 0;
  socklen_t length = sizeof(address);
  const bool ok = bind(fd, reinterpret_cast<sockaddr*>(&address), sizeof(address)) == 0 &&
                  getsockname(fd, reinterpret_cast<sockaddr*>(&address), &length) == 0;
  close(fd);
  DND_CHECK(ok, "--nproc: no free port on the loopback (set MASTER_PORT and start the ranks yourself)");
  return ntohs(address.sin_port);
}

bool run_local_ranks(const std::vector<std::string>& args, int64_t nproc) {
  DND_CHECK(nproc >= 1 && nproc <= 1024, "--nproc ", nproc, ": give 1..1024 ranks");
  const std::string port = std::to_string(free_local_port());
  ProcessPool pool;
  for (int64_t r = 0; r < nproc; ++r) {
    ProcessJob job;
    job.args = args;
    job.environment = {{"RANK", std::to_string(r)},
                       {"LOCAL_RANK", std::to_string(r)},
                       {"WORLD_SIZE", std::to_string(nproc)},
                       {"MASTER_ADDR", "127.0.0.1"},
                       {"MASTER_PORT", port}};
    pool.start(job, r);
  }
  bool ok = true;
  while (pool.running() > 0) {
    const auto ended = pool.wait_one();
    if (!ended.ok && ok) {
      std::fprintf(stderr, "--nproc: rank %lld failed; ending the other ranks\n",
                   static_cast<long long>(ended.id));
      pool.terminate_all();
    }
    ok = ok && ended.ok;
  }
  return ok;
}

#ifdef DND_HAVE_C10D_GLOO

bool data_parallel_available() {
  return true;
}

struct DataParallelGroup::Impl {
  c10::intrusive_ptr<c10d::Store> store;
  c10::intrusive_ptr<c10d::ProcessGroupGloo> group;
  std::string where;  // "rank R of N"

  // attach(): the parameters, their hooks and buckets.
  struct Bucket {
    std::vector<size_t> members;  // indices into `parameters`
  };
  std::vector<at::Tensor> parameters;
  std::vector<unsigned> hooks;
  std::vector<Bucket> buckets;
  std::vector<size_t> bucket_of;
  // One backward pass: the gradients backward computed (undefined where it did not reach a parameter), the
  // members each bucket still waits for, and the allreduces started, in bucket order.
  std::vector<at::Tensor> computed;
  std::vector<size_t> waiting;
  size_t next_start = 0;
  std::vector<std::vector<at::Tensor>> flats;
  std::vector<c10::intrusive_ptr<c10d::Work>> works;

  // Waits for one collective; a failure (a rank that died, a timeout) names this rank.
  void wait(const char* what, const c10::intrusive_ptr<c10d::Work>& work) {
    try {
      work->wait();
    } catch (const std::exception& e) {
      throw Error(str_cat(
          "data-parallel training, ", where, ": the ", what,
          " failed (another rank stopped, or a step took longer than runtime.distributed_timeout_s): ",
          e.what()));
    }
  }
  // Runs one collective and waits for it.
  template <class Start>
  void collective(const char* what, Start start) {
    c10::intrusive_ptr<c10d::Work> work;
    try {
      work = start();
    } catch (const std::exception& e) {
      throw Error(str_cat("data-parallel training, ", where, ": the ", what, " could not start: ", e.what()));
    }
    wait(what, work);
  }

  void reset_pass() {
    computed.assign(parameters.size(), at::Tensor());
    waiting.clear();
    for (const auto& b : buckets) waiting.push_back(b.members.size());
    next_start = 0;
    flats.assign(buckets.size(), {});
    works.assign(buckets.size(), {});
  }

  // The hook of parameter i: backward computed its gradient.
  void on_gradient(size_t i, const at::Tensor& grad) {
    // Its bucket may already be on its way: a second pass would be summed into .grad but not into the mean.
    DND_CHECK(!computed[i].defined(), "data-parallel training, ", where,
              ": a second backward pass before average_gradients (one backward per optimiser step)");
    computed[i] = grad;
    --waiting[bucket_of[i]];
    while (next_start < buckets.size() && waiting[next_start] == 0) start(next_start++);
  }

  // Starts bucket b's allreduce (zeros for members backward did not reach here).
  void start(size_t b) {
    std::vector<at::Tensor> pieces;
    for (size_t i : buckets[b].members) {
      pieces.push_back(computed[i].defined() ? computed[i].detach().reshape({-1})
                                             : at::zeros({parameters[i].numel()}, parameters[i].options()));
    }
    flats[b] = {at::cat(pieces).to(at::kCPU).contiguous()};
    try {
      works[b] = group->allreduce(flats[b]);
    } catch (const std::exception& e) {
      throw Error(str_cat("data-parallel training, ", where, ": the allreduce of the gradients could not start: ",
                          e.what()));
    }
  }
};

DataParallelGroup::DataParallelGroup(const DistributedEnvironment& environment,
                                     std::chrono::milliseconds timeout)
    : impl_(std::make_unique<Impl>()), rank_(environment.rank), world_size_(environment.world_size) {
  impl_->where = str_cat("rank ", rank_, " of ", world_size_);
  try {
    c10d::TCPStoreOptions options;
    options.port = static_cast<uint16_t>(environment.master_port);
    options.isServer = rank_ == 0;
    options.numWorkers = static_cast<size_t>(world_size_);
    options.waitWorkers = true;
    options.timeout = timeout;
    impl_->store = c10::make_intrusive<c10d::TCPStore>(environment.master_addr, options);
    auto gloo = c10d::ProcessGroupGloo::Options::create(timeout);
    // GLOO_SOCKET_IFNAME names the network interface (as in PyTorch); else the host name's address, or the
    // loopback where it does not resolve.
    const char* interface = std::getenv("GLOO_SOCKET_IFNAME");
    gloo->devices.push_back(interface != nullptr && *interface != '\0'
                                ? c10d::ProcessGroupGloo::createDeviceForInterface(interface)
                                : c10d::ProcessGroupGloo::createDefaultDevice());
    impl_->group = c10::make_intrusive<c10d::ProcessGroupGloo>(impl_->store, static_cast<int>(rank_),
                                                               static_cast<int>(world_size_), gloo);
  } catch (const Error&) {
    throw;
  } catch (const std::exception& e) {
    throw Error(str_cat("data-parallel training, ", impl_->where,
                        ": could not meet the other ranks at MASTER_ADDR=", environment.master_addr,
                        " MASTER_PORT=", environment.master_port, " within ", timeout.count() / 1000.0,
                        " s (are all WORLD_SIZE ranks started, and the port free?): ", e.what()));
  }
}

DataParallelGroup::~DataParallelGroup() {
  for (size_t i = 0; i < impl_->hooks.size(); ++i) impl_->parameters[i].remove_hook(impl_->hooks[i]);
}

void DataParallelGroup::attach(const std::vector<at::Tensor>& parameters, int64_t bucket_bytes) {
  DND_CHECK(impl_->parameters.empty(), "internal: DataParallelGroup::attach is called twice");
  for (const auto& p : parameters)
    if (p.requires_grad()) impl_->parameters.push_back(p);
  auto& params = impl_->parameters;
  impl_->bucket_of.assign(params.size(), 0);
  int64_t bytes = 0;
  for (size_t k = params.size(); k-- > 0;) {  // reverse order: backward reaches the last parameters first
    auto& buckets = impl_->buckets;
    const bool fits = !buckets.empty() && params[buckets.back().members.front()].scalar_type() ==
                                              params[k].scalar_type() &&
                      params[buckets.back().members.front()].device() == params[k].device() &&
                      bytes + static_cast<int64_t>(params[k].nbytes()) <= bucket_bytes;
    if (!fits) {
      buckets.emplace_back();
      bytes = 0;
    }
    buckets.back().members.push_back(k);
    bytes += static_cast<int64_t>(params[k].nbytes());
    impl_->bucket_of[k] = buckets.size() - 1;
  }
  impl_->reset_pass();
  Impl* impl = impl_.get();
  for (size_t i = 0; i < params.size(); ++i)
    impl_->hooks.push_back(params[i].register_hook([impl, i](const at::Tensor& grad) { impl->on_gradient(i, grad); }));
}

void DataParallelGroup::average_gradients() {
  auto& impl = *impl_;
  if (impl.parameters.empty()) return;
  while (impl.next_start < impl.buckets.size()) impl.start(impl.next_start++);
  // Which parameters backward reached on any rank (after the buckets: the same order on every rank).
  std::vector<float> reached;
  for (const auto& g : impl.computed) reached.push_back(g.defined() ? 1.0f : 0.0f);
  std::vector<at::Tensor> flags{at::tensor(reached)};
  impl.collective("allreduce of which gradients exist", [&] { return impl.group->allreduce(flags); });
  const auto any = flags[0].gt(0);
  const auto* any_rank = any.data_ptr<bool>();
  at::NoGradGuard no_grad;
  for (size_t b = 0; b < impl.buckets.size(); ++b) {
    impl.wait("allreduce of the gradients", impl.works[b]);
    auto& flat = impl.flats[b][0];
    flat.div_(static_cast<double>(world_size_));
    int64_t offset = 0;
    for (size_t i : impl.buckets[b].members) {
      auto& p = impl.parameters[i];
      const int64_t n = p.numel();
      if (any_rank[i]) {
        const auto mean = flat.narrow(0, offset, n).view(p.sizes());
        if (p.grad().defined())
          p.mutable_grad().copy_(mean);
        else
          p.mutable_grad() = mean.to(p.device(), /*non_blocking=*/false, /*copy=*/true);
      }
      offset += n;
    }
  }
  impl.reset_pass();
}

void DataParallelGroup::broadcast_from_first(const std::vector<at::Tensor>& tensors) {
  for (const auto& t : tensors) {
    std::vector<at::Tensor> host{t.detach().to(at::kCPU).contiguous()};
    impl_->collective("broadcast of rank 0's weights", [&] { return impl_->group->broadcast(host); });
    at::NoGradGuard no_grad;
    t.detach().copy_(host[0]);
  }
}

double DataParallelGroup::mean(double value) {
  std::vector<at::Tensor> one{at::full({1}, value, at::kDouble)};
  impl_->collective("allreduce of the loss", [&] { return impl_->group->allreduce(one); });
  return one[0].item<double>() / static_cast<double>(world_size_);
}

void DataParallelGroup::barrier() {
  impl_->collective("barrier", [&] { return impl_->group->barrier(); });
}

#else  // no c10d Gloo in this build

bool data_parallel_available() {
  return false;
}

struct DataParallelGroup::Impl {};

DataParallelGroup::DataParallelGroup(const DistributedEnvironment& environment, std::chrono::milliseconds)
    : rank_(environment.rank), world_size_(environment.world_size) {
  throw Error(str_cat("WORLD_SIZE=", world_size_,
                      ": this build has no c10d Gloo for data-parallel training; install libgloo-dev "
                      "(bash third_party/install_deps.sh) and configure the build again"));
}

DataParallelGroup::~DataParallelGroup() = default;
void DataParallelGroup::attach(const std::vector<at::Tensor>&, int64_t) {}
void DataParallelGroup::average_gradients() {}
void DataParallelGroup::broadcast_from_first(const std::vector<at::Tensor>&) {}
double DataParallelGroup::mean(double value) {
  return value;
}
void DataParallelGroup::barrier() {}

#endif

}  // namespace dnd
