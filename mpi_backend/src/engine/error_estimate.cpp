// error_estimate.cpp: the calibration cache, its worker thread and the reply fields.
#include "engine/error_estimate.h"

#include <pthread.h>
#include <sched.h>

#include <algorithm>
#include <cmath>

#include "distribution/home_slab.h"
#include "io/volume_io.h"
#include "view/footprint.h"

namespace sw {

Volume bounded_volume_copy(const std::string& path, const std::string& cache_dir, size_t max_voxels) {
  const VolumeFileInfo info = read_volume_info(path);
  size_t offset = 0;
  const std::string raw = raw_payload_path(info, cache_dir, &offset);
  const std::array<int, 3> n = info.dims;
  int k = 1;  // stride
  auto count = [&](int s) { return size_t((n[0] + s - 1) / s) * ((n[1] + s - 1) / s) * ((n[2] + s - 1) / s); };
  while (count(k) > std::max<size_t>(max_voxels, 1)) ++k;
  Volume v;
  v.dims = {(n[0] + k - 1) / k, (n[1] + k - 1) / k, (n[2] + k - 1) / k};
  v.spacing = {info.spacing.x * k, info.spacing.y * k, info.spacing.z * k};
  v.dtype = info.dtype;
  v.name = info.name;
  v.data.resize(v.voxel_count());
  double lo = INFINITY, hi = -INFINITY;
  // A few slices at a time: what is read beyond the copy stays within about 8 MiB.
  const size_t slice = size_t(n[0]) * n[1];
  const int chunk = std::max<int>(1, static_cast<int>((size_t(8) << 20) / (slice * sizeof(float) + 1)));
  for (int z0 = 0; z0 < n[2]; z0 += chunk) {
    const int z1 = std::min(n[2], z0 + chunk);
    const Volume part = read_slab(info, raw, offset, z0, z1);
    lo = std::min(lo, part.value_range[0]);
    hi = std::max(hi, part.value_range[1]);
    for (int z = z0; z < z1; ++z) {
      if (z % k) continue;
      for (int y = 0; y < n[1]; y += k)
        for (int x = 0; x < n[0]; x += k) v.data[v.index(x / k, y / k, z / k)] = part.at(x, y, z - z0);
    }
  }
  v.value_range = {lo, hi};
  return v;
}

VolumeSource file_volume_source(DatasetCatalog catalog, std::string cache_dir, size_t max_voxels) {
  return [catalog = std::move(catalog), cache_dir = std::move(cache_dir), max_voxels](const std::string& dataset) {
    return std::make_shared<const Volume>(bounded_volume_copy(catalog.resolve(dataset), cache_dir, max_voxels));
  };
}

const char* estimate_status_name(EstimateStatus s) {
  switch (s) {
    case EstimateStatus::ready: return "ready";
    case EstimateStatus::nearest: return "nearest";
    case EstimateStatus::pending: return "pending";
    case EstimateStatus::unsupported: return "unsupported";
    case EstimateStatus::failed: return "failed";
  }
  return "pending";
}

const char* choice_status_name(ChoiceStatus s) {
  switch (s) {
    case ChoiceStatus::met: return "met";
    case ChoiceStatus::unmet: return "unmet";
    case ChoiceStatus::pending: return "pending";
    case ChoiceStatus::unsupported: return "unsupported";
  }
  return "pending";
}

QualitySetting setting_of(const Request& r) { return {r.ert, r.min_opacity, r.slice_samples}; }

void apply(const QualitySetting& s, Request& r) {
  r.ert = s.ert;
  r.min_opacity = s.min_opacity;
  r.slice_samples = s.slice_samples;
}

std::string calibration_key(const Request& r) {
  // The reference ray caster composites front to back over the whole volume.
  if (r.blend != BlendMode::composite || !(r.crop == CropBox{}) || !r.clip_planes.empty()) return "";
  const std::string shading = r.shading ? (*r.shading ? "on" : "off") : "tf";
  return r.dataset + "\x1f" + shading + "\x1f" + transfer_function_to_json(r.tf).dump();
}

ErrorEstimator::ErrorEstimator(VolumeSource source, EstimatorOptions options)
    : source_(std::move(source)), options_(std::move(options)) {
  worker_ = std::thread([this] { work(); });
}

ErrorEstimator::~ErrorEstimator() {
  {
    std::lock_guard<std::mutex> lock(mu_);
    stop_ = true;
  }
  cv_.notify_all();
  worker_.join();
}

std::list<ErrorEstimator::Entry>::iterator ErrorEstimator::find_locked(const std::string& key) {
  auto it = std::find_if(entries_.begin(), entries_.end(), [&](const Entry& e) { return e.key == key; });
  if (it != entries_.end() && it != entries_.begin()) entries_.splice(entries_.begin(), entries_, it);
  return it == entries_.end() ? it : entries_.begin();
}

void ErrorEstimator::store_locked(Entry e) {
  auto it = std::find_if(entries_.begin(), entries_.end(), [&](const Entry& x) { return x.key == e.key; });
  if (it != entries_.end()) entries_.erase(it);
  entries_.push_front(std::move(e));
  while (entries_.size() > std::max<size_t>(options_.max_entries, 1)) entries_.pop_back();
}

const ErrorEstimator::Entry* ErrorEstimator::lookup_locked(const Request& r, EstimateStatus* why) {
  const std::string key = calibration_key(r);
  if (key.empty()) {
    *why = EstimateStatus::unsupported;
    return nullptr;
  }
  auto it = find_locked(key);
  *why = it == entries_.end() ? EstimateStatus::pending : EstimateStatus::failed;
  return it == entries_.end() || !it->calibration ? nullptr : &*it;
}

FrameEstimate ErrorEstimator::estimate(const Request& r) {
  FrameEstimate out;
  std::lock_guard<std::mutex> lock(mu_);
  const Entry* e = lookup_locked(r, &out.status);
  if (!e) return out;
  const QualitySetting s = setting_of(r);
  const SettingCalibration* c = e->calibration->nearest(s);
  out.status = c->setting == s ? EstimateStatus::ready : EstimateStatus::nearest;
  out.coverage = footprint_fraction(r.view, e->dims, e->spacing);
  out.rmse = expected_rmse(*c, out.coverage);
  return out;
}

QualityChoice ErrorEstimator::choose(const Request& r) {
  QualityChoice out;
  out.setting = setting_of(r);
  std::lock_guard<std::mutex> lock(mu_);
  EstimateStatus why;
  const Entry* it = lookup_locked(r, &why);
  if (!it) {
    out.status = why == EstimateStatus::pending ? ChoiceStatus::pending : ChoiceStatus::unsupported;
    return out;
  }
  const double coverage = footprint_fraction(r.view, it->dims, it->spacing);
  const SettingCalibration* fastest = nullptr;  // within the bound
  const SettingCalibration* best = nullptr;     // most accurate
  for (const SettingCalibration& c : it->calibration->settings) {
    const double e = expected_rmse(c, coverage);
    if (!best || e < expected_rmse(*best, coverage)) best = &c;
    if (r.max_rmse && e <= *r.max_rmse && (!fastest || c.cpu_ms < fastest->cpu_ms)) fastest = &c;
  }
  out.status = fastest ? ChoiceStatus::met : ChoiceStatus::unmet;
  out.setting = (fastest ? fastest : best)->setting;
  return out;
}

void ErrorEstimator::request_calibration(const Request& r) {
  const std::string key = calibration_key(r);
  if (key.empty()) return;
  {
    std::lock_guard<std::mutex> lock(mu_);
    if (key == running_ || find_locked(key) != entries_.end()) return;
    auto queued = std::find_if(pending_.begin(), pending_.end(), [&](const Job& j) { return j.key == key; });
    if (queued != pending_.end()) pending_.erase(queued);  // to the back: the newest runs first
    pending_.push_back({key, r.dataset, r.tf, r.shading});
    while (pending_.size() > std::max<size_t>(options_.max_pending, 1)) pending_.pop_front();
  }
  cv_.notify_all();
}

void ErrorEstimator::forget(const std::string& dataset) {
  std::lock_guard<std::mutex> lock(mu_);
  entries_.remove_if([&](const Entry& e) { return e.dataset == dataset; });
  pending_.remove_if([&](const Job& j) { return j.dataset == dataset; });
  if (running_dataset_ == dataset) running_forgotten_ = true;
}

namespace {
int64_t steady_ns() {
  return std::chrono::duration_cast<std::chrono::nanoseconds>(std::chrono::steady_clock::now().time_since_epoch())
      .count();
}
}  // namespace

bool ErrorEstimator::wait_until_quiet() {
  const int64_t quiet = std::chrono::duration_cast<std::chrono::nanoseconds>(options_.quiet).count();
  while (!stop_ && (in_flight_.load() > 0 || steady_ns() - last_activity_ns_.load() < quiet))
    std::this_thread::sleep_for(std::chrono::milliseconds(5));
  return !stop_;
}

nlohmann::json ErrorEstimator::resolve(Request& r, std::string& header) {
  ++in_flight_;
  last_activity_ns_ = steady_ns();
  if (r.type != RequestType::render || !r.max_rmse) return nullptr;
  const QualityChoice c = choose(r);
  if (c.status == ChoiceStatus::met || c.status == ChoiceStatus::unmet) {
    apply(c.setting, r);
    nlohmann::json j = nlohmann::json::parse(header);  // valid: it was parsed already
    const nlohmann::json chosen = c.setting.to_json();
    for (const auto& [name, value] : chosen.items()) j["quality"][name] = value;
    header = j.dump();
  }
  return choice_status_name(c.status);
}

void ErrorEstimator::annotate(const Request& r, const nlohmann::json& note, nlohmann::json& h) {
  for (int n = in_flight_.load(); n > 0 && !in_flight_.compare_exchange_weak(n, n - 1);) {
  }
  last_activity_ns_ = steady_ns();
  if (r.type == RequestType::unload) forget(r.dataset);
  if (r.type != RequestType::render || !h.value("ok", false)) return;
  const FrameEstimate e = estimate(r);
  nlohmann::json used = setting_of(r).to_json();
  used["mode"] = r.interactive ? "interactive" : "still";
  h["quality_used"] = used;
  h["estimated_rmse"] = e.rmse ? nlohmann::json(*e.rmse) : nlohmann::json(nullptr);
  h["estimate"] = estimate_status_name(e.status);
  if (note.is_string()) h["quality_choice"] = note;
  if (e.status == EstimateStatus::pending) request_calibration(r);
}

bool ErrorEstimator::wait_idle(std::chrono::milliseconds timeout) {
  std::unique_lock<std::mutex> lock(mu_);
  return cv_.wait_for(lock, timeout, [&] { return pending_.empty() && running_.empty(); });
}

std::optional<Calibration> ErrorEstimator::calibration_of(const Request& r) {
  std::lock_guard<std::mutex> lock(mu_);
  auto it = find_locked(calibration_key(r));
  if (it == entries_.end()) return std::nullopt;
  return it->calibration;
}

size_t ErrorEstimator::entries() const {
  std::lock_guard<std::mutex> lock(mu_);
  return entries_.size();
}

size_t ErrorEstimator::pending() const {
  std::lock_guard<std::mutex> lock(mu_);
  return pending_.size();
}

namespace {

// SCHED_IDLE: below every nice level; the kernel runs the thread only on an otherwise idle core. Only while
// it computes: holding the estimator's lock at that priority could keep rank 0's serve loop waiting on it.
void set_idle_priority(bool idle) {
  sched_param p{};
  pthread_setschedparam(pthread_self(), idle ? SCHED_IDLE : SCHED_OTHER, &p);
}

}  // namespace

void ErrorEstimator::work() {
  while (true) {
    Job job;
    {
      std::unique_lock<std::mutex> lock(mu_);
      cv_.wait(lock, [&] { return stop_ || !pending_.empty(); });
      if (stop_) return;
      job = std::move(pending_.back());
      pending_.pop_back();
      running_ = job.key;
      running_dataset_ = job.dataset;
      running_forgotten_ = false;
    }
    Entry e;
    e.key = job.key;
    e.dataset = job.dataset;
    bool stopped = false;
    if (options_.idle_priority) set_idle_priority(true);
    try {
      if (wait_until_quiet()) {
        std::shared_ptr<const Volume> volume = source_(job.dataset);
        e.dims = volume->dims;
        e.spacing = volume->spacing;
        e.calibration = calibrate(volume, job.tf, job.shading, options_.calibration, [this] { return wait_until_quiet(); });
      }
      stopped = !e.calibration && stop_;
    } catch (const std::exception&) {
      e.calibration.reset();  // failed: kept, so that it is not tried again frame after frame
    }
    if (options_.idle_priority) set_idle_priority(false);
    {
      std::lock_guard<std::mutex> lock(mu_);
      running_.clear();
      running_dataset_.clear();
      if (!stopped && !running_forgotten_) store_locked(std::move(e));
      ++runs_;
    }
    cv_.notify_all();
  }
}

}  // namespace sw
