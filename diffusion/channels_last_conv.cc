#include "diffusion/channels_last_conv.h"

#include <atomic>
#include <exception>
#include <iterator>
#include <list>
#include <map>
#include <mutex>
#include <tuple>
#include <unordered_map>
#include <vector>

#include <omp.h>

#include "absl/strings/str_cat.h"
#include "oneapi/dnnl/dnnl.hpp"

namespace walkgen {
namespace {
using dt = dnnl::memory::data_type;
using tag = dnnl::memory::format_tag;

const dnnl::engine& Engine() {
  static const dnnl::engine* engine = new dnnl::engine(dnnl::engine::kind::cpu, 0);
  return *engine;
}

// One per thread: a CPU stream is cheap but not free, and the pass's threads run at once.
dnnl::stream& ThreadStream() {
  thread_local dnnl::stream stream(Engine());
  return stream;
}

// A layer keeps at most this many weight layouts; past it, it starts over (a plan keeps its
// own), so that shapes asking for ever new layouts cannot grow memory.
constexpr size_t kMaxWeightLayouts = 8;

// A primitive for one layer at one (rows, frames), with the weights in its layout.
struct Plan {
  dnnl::convolution_forward primitive;
  dnnl::memory::desc src, dst, scratchpad;
  std::shared_ptr<dnnl::memory> weights;
};

// The plans of every layer, least recently used first out past kMaxCachedPlans: each holds
// oneDNN's code for its shape (about 0.125 MB), and a server meets a new (rows, frames) with
// nearly every new mix of request lengths, so a cache per layer without a common bound grew by
// 0.6 GB over 147 lengths.
class PlanCache {
 public:
  using Key = std::tuple<uint64_t, int64_t, int64_t, int>;  // layer, rows, frames, threads (PlanThreads)

  std::shared_ptr<const Plan> Find(const Key& key) {
    std::lock_guard<std::mutex> lock(mu_);
    auto it = index_.find(key);
    if (it == index_.end()) return nullptr;
    lru_.splice(lru_.end(), lru_, it->second);
    return it->second->second;
  }
  void Insert(const Key& key, std::shared_ptr<const Plan> plan) {
    std::lock_guard<std::mutex> lock(mu_);
    if (index_.count(key) > 0) return;
    lru_.emplace_back(key, std::move(plan));
    index_.emplace(key, std::prev(lru_.end()));
    while (lru_.size() > ChannelsLastConv1d::kMaxCachedPlans) {
      index_.erase(lru_.front().first);
      lru_.pop_front();
    }
  }
  void Erase(uint64_t layer) {
    std::lock_guard<std::mutex> lock(mu_);
    for (auto it = lru_.begin(); it != lru_.end();) {
      if (std::get<0>(it->first) != layer) {
        ++it;
        continue;
      }
      index_.erase(it->first);
      it = lru_.erase(it);
    }
  }
  size_t size() {
    std::lock_guard<std::mutex> lock(mu_);
    return lru_.size();
  }

 private:
  std::mutex mu_;
  std::list<std::pair<Key, std::shared_ptr<const Plan>>> lru_;
  std::map<Key, std::list<std::pair<Key, std::shared_ptr<const Plan>>>::iterator> index_;
};

PlanCache& Plans() {
  static PlanCache* cache = new PlanCache();
  return *cache;
}

std::atomic<uint64_t> g_next_layer{1};

// The thread count a primitive made here is fixed to. oneDNN takes it from OpenMP's setting on
// the calling thread when it makes the primitive (inside a pass's parallel region too, where
// that setting is still the team's size) and starts that many threads at every run outside a
// parallel region: a plan made by a server of 2 threads and run by a later server's lane of 1
// ran each convolution on a team of two, the two lanes on four threads of two cores (a batch-1
// pass 2.9 ms against 2.2). Inside a parallel region a primitive runs on the calling thread alone.
int PlanThreads() { return omp_get_max_threads(); }
}  // namespace

struct ChannelsLastConv1d::State {
  uint64_t id = g_next_layer.fetch_add(1);  // never reused, so a plan cannot outlive its layer's key
  std::vector<float> weight;                // as given, (out, in, kernel): each new layout's source
  std::mutex mu;                            // making plans, and the layouts
  std::vector<std::pair<dnnl::memory::desc, std::shared_ptr<dnnl::memory>>> layouts;
  std::shared_ptr<dnnl::memory> bias_memory;
};

ChannelsLastConv1d::ChannelsLastConv1d(const Conv1dShape& shape, bool bf16, std::unique_ptr<State> state)
    : shape_(shape), bf16_(bf16), state_(std::move(state)) {}

ChannelsLastConv1d::~ChannelsLastConv1d() { Plans().Erase(state_->id); }

size_t ChannelsLastConv1d::CachedPlans() { return Plans().size(); }

absl::StatusOr<std::unique_ptr<ChannelsLastConv1d>> ChannelsLastConv1d::Create(const Conv1dShape& s,
                                                                               const float* weight, const float* bias,
                                                                               bool bf16) {
  if (s.in < 1 || s.out < 1 || s.kernel < 1 || s.stride < 1 || s.pad < 0 || s.dilation < 1)
    return absl::InvalidArgumentError(absl::StrCat("ChannelsLastConv1d: bad shape in ", s.in, " out ", s.out,
                                                   " kernel ", s.kernel, " stride ", s.stride, " pad ", s.pad,
                                                   " dilation ", s.dilation));
  if (s.groups != 1) return absl::UnimplementedError("ChannelsLastConv1d: grouped convolutions");
  auto state = std::make_unique<State>();
  state->weight.assign(weight, weight + s.out * s.in * s.kernel);
  try {
    if (bias != nullptr) {
      state->bias_memory = std::make_shared<dnnl::memory>(dnnl::memory::desc({s.out}, dt::f32, tag::a), Engine());
      std::copy(bias, bias + s.out, static_cast<float*>(state->bias_memory->get_data_handle()));
    }
  } catch (const std::exception& e) {
    return absl::InternalError(absl::StrCat("ChannelsLastConv1d: oneDNN: ", e.what()));
  }
  return std::unique_ptr<ChannelsLastConv1d>(new ChannelsLastConv1d(s, bf16, std::move(state)));
}

absl::Status ChannelsLastConv1d::Run(const void* src, int64_t rows, int64_t frames, float* dst) {
  const int64_t out_frames = shape_.OutFrames(frames);
  if (rows < 1 || frames < 1 || out_frames < 1)
    return absl::InvalidArgumentError(absl::StrCat("ChannelsLastConv1d: ", rows, " rows of ", frames, " frames"));
  State& st = *state_;
  try {
    const PlanCache::Key key{st.id, rows, frames, PlanThreads()};
    std::shared_ptr<const Plan> plan = Plans().Find(key);
    if (plan == nullptr) {
      std::lock_guard<std::mutex> lock(st.mu);
      plan = Plans().Find(key);  // made by the other thread meanwhile?
      if (plan == nullptr) {
        const dt input = bf16_ ? dt::bf16 : dt::f32;
        const dnnl::memory::desc src_md({rows, shape_.in, frames}, input, tag::nwc);
        const dnnl::memory::desc dst_md({rows, shape_.out, out_frames}, dt::f32, tag::nwc);
        const dnnl::memory::desc any_weights({shape_.out, shape_.in, shape_.kernel}, input, tag::any);
        const dnnl::memory::dims strides = {shape_.stride}, dilates = {shape_.dilation - 1},
                                 pad = {shape_.pad};
        const dnnl::convolution_forward::desc d =
            st.bias_memory != nullptr
                ? dnnl::convolution_forward::desc(dnnl::prop_kind::forward_inference,
                                                  dnnl::algorithm::convolution_direct, src_md, any_weights,
                                                  st.bias_memory->get_desc(), dst_md, strides, dilates, pad, pad)
                : dnnl::convolution_forward::desc(dnnl::prop_kind::forward_inference,
                                                  dnnl::algorithm::convolution_direct, src_md, any_weights,
                                                  dnnl::memory::desc(), dst_md, strides, dilates, pad, pad);
        // A scratchpad per call, not per primitive: both compute threads may run the same
        // primitive at once (shares of equal shape), and a library-held scratchpad is shared.
        dnnl::primitive_attr attr;
        attr.set_scratchpad_mode(dnnl::scratchpad_mode::user);
        const dnnl::convolution_forward::primitive_desc pd(d, attr, Engine());
        // The weights in the layout this primitive wants: reordered (and rounded) once per
        // layout, shared by every shape that wants the same.
        std::shared_ptr<dnnl::memory> weights;
        for (const auto& [desc, memory] : st.layouts)
          if (desc == pd.weights_desc()) weights = memory;
        if (weights == nullptr) {
          if (st.layouts.size() >= kMaxWeightLayouts) st.layouts.clear();
          dnnl::memory dense(dnnl::memory::desc({shape_.out, shape_.in, shape_.kernel}, dt::f32, tag::oiw), Engine(),
                             st.weight.data());
          weights = std::make_shared<dnnl::memory>(pd.weights_desc(), Engine());
          dnnl::reorder(dense, *weights).execute(ThreadStream(), dense, *weights);
          ThreadStream().wait();
          st.layouts.emplace_back(pd.weights_desc(), weights);
        }
        auto made = std::make_shared<const Plan>(Plan{dnnl::convolution_forward(pd), pd.src_desc(), pd.dst_desc(),
                                                      pd.scratchpad_desc(), std::move(weights)});
        Plans().Insert(key, made);
        plan = std::move(made);
      }
    }
    dnnl::memory src_memory(plan->src, Engine(), const_cast<void*>(src));
    dnnl::memory dst_memory(plan->dst, Engine(), dst);
    std::unordered_map<int, dnnl::memory> args = {
        {DNNL_ARG_SRC, src_memory}, {DNNL_ARG_WEIGHTS, *plan->weights}, {DNNL_ARG_DST, dst_memory}};
    if (st.bias_memory != nullptr) args.emplace(DNNL_ARG_BIAS, *st.bias_memory);
    thread_local std::vector<uint8_t> scratch;  // grows to the largest need, then no allocation
    if (scratch.size() < plan->scratchpad.get_size()) scratch.resize(plan->scratchpad.get_size());
    args.emplace(DNNL_ARG_SCRATCHPAD, dnnl::memory(plan->scratchpad, Engine(), scratch.data()));
    plan->primitive.execute(ThreadStream(), args);
    ThreadStream().wait();
  } catch (const std::exception& e) {
    return absl::InternalError(absl::StrCat("ChannelsLastConv1d: oneDNN: ", e.what()));
  }
  return absl::OkStatus();
}

}  // namespace walkgen
