// error_estimate.h: the expected error of every frame, and settings picked for a requested bound.
//
// Rank 0 keeps an ErrorEstimator. After a render of a data set and transfer function it has
// not calibrated, it queues a calibration (engine/calibration.h), which one worker thread runs
// at SCHED_IDLE priority: it gets a core only while no frame, no other rank and no other process
// wants it, so it never delays the request that triggered it or the frames after it (measured:
// bench_estimate, docs/estimate.md). Until the calibration is ready the reply says `estimate:
// "pending"` and `estimated_rmse: null`.
//
// The calibration renders from its own bounded copy of the scalar volume, read from the file
// (the engine's ranks keep classes and slabs, and in the distributed residency rank 0 holds only
// its home slab): every voxel when the volume has at most `max_voxels`, else every k-th voxel
// along each axis (spacing times k). The copy exists only while a calibration runs.
//
// Bounds: at most `max_entries` calibrations are kept (least recently used dropped first), at
// most `max_pending` wait (the oldest dropped first: while a user drags a transfer function only
// the latest ones matter; a dropped one is queued again by its next frame).
#pragma once

#include <atomic>
#include <chrono>
#include <condition_variable>
#include <cstdint>
#include <functional>
#include <list>
#include <memory>
#include <mutex>
#include <optional>
#include <string>
#include <thread>

#include <nlohmann/json.hpp>

#include "engine/calibration.h"
#include "protocol/dataset_catalog.h"
#include "protocol/protocol.h"

namespace sw {

// The scalar volume a calibration of `dataset` renders (throws on a missing or bad file).
using VolumeSource = std::function<std::shared_ptr<const Volume>(const std::string& dataset)>;

// Reads `path`'s volume slab by slab into a copy of at most `max_voxels` voxels: every voxel, or
// every k-th along each axis for the smallest k that fits (spacing times k). value_range is the
// whole file's, as the engine's classification uses it.
Volume bounded_volume_copy(const std::string& path, const std::string& cache_dir, size_t max_voxels);
VolumeSource file_volume_source(DatasetCatalog catalog, std::string cache_dir, size_t max_voxels);

enum class EstimateStatus {
  ready,        // the frame's setting was calibrated
  nearest,      // the estimate of the nearest calibrated setting (the frame's is not a candidate)
  pending,      // the calibration has not finished
  unsupported,  // the reference renders no such frame: a blend mode other than composite, a crop or clip
  failed,       // the calibration could not run (the data set's file could not be read)
};
const char* estimate_status_name(EstimateStatus s);

enum class ChoiceStatus {
  met,          // the fastest calibrated setting whose estimate is within quality.max_rmse
  unmet,        // no setting's estimate is within it: the most accurate one
  pending,      // not calibrated yet: the request's own settings (exact by default)
  unsupported,  // as EstimateStatus::unsupported (or failed): the request's own settings
};
const char* choice_status_name(ChoiceStatus s);

struct FrameEstimate {
  EstimateStatus status = EstimateStatus::pending;
  std::optional<double> rmse;  // expected RMSE, 0..255 (ready and nearest)
  double coverage = 0;         // the frame's footprint fraction (view/footprint.h)
};

struct QualityChoice {
  ChoiceStatus status = ChoiceStatus::pending;
  QualitySetting setting;      // what the frame renders with
};

struct EstimatorOptions {
  size_t max_entries = 16;                   // calibrations kept
  size_t max_pending = 4;                    // calibrations waiting
  CalibrationOptions calibration;
  bool idle_priority = true;                 // the worker at SCHED_IDLE (tests turn it off: a loaded host starves it)
  // The worker renders only while no request is in flight and none came for this long: a SCHED_IDLE
  // thread that is running when a request arrives still delayed its reply (by about 8 ms per frame
  // measured at P = 2, bench_estimate_frames), so during an orbit the calibration waits. 500 ms, not
  // 50: with 50 a transfer-function edit stream (a user dragging a point, bench_parallel's tf-edit row)
  // met a calibration started in each pause, and its frames took 64-76 ms at P = 2 instead of 30-35.
  std::chrono::milliseconds quiet{500};
};

// The request's quality knobs, and the same written into a request.
QualitySetting setting_of(const Request& r);
void apply(const QualitySetting& s, Request& r);

// What a calibration is keyed by: data set, transfer function and shading switch ("" when unsupported).
std::string calibration_key(const Request& r);

class ErrorEstimator {
 public:
  ErrorEstimator(VolumeSource source, EstimatorOptions options = {});
  ~ErrorEstimator();  // stops the worker (a running calibration stops at its next render)
  ErrorEstimator(const ErrorEstimator&) = delete;
  ErrorEstimator& operator=(const ErrorEstimator&) = delete;

  // The expected error of rendering `r` as it stands (its quality settings and view).
  FrameEstimate estimate(const Request& r);
  // For a request with quality.max_rmse: the setting to render it with.
  QualityChoice choose(const Request& r);
  // Queues r's calibration unless it is kept, running or unsupported.
  void request_calibration(const Request& r);
  // Drops a data set's calibrations (it was unloaded or deleted).
  void forget(const std::string& dataset);

  // The serve loop's hooks on rank 0 (pool/pool_loop.h), which also tell the worker when the pool is
  // busy (a request between resolve and annotate). resolve: before the request is
  // broadcast, a render with quality.max_rmse gets the chosen settings, in `r` and in its header
  // text (which the other ranks parse). annotate: on the reply, quality_used, estimated_rmse,
  // estimate and (with max_rmse) quality_choice; queues the calibration; an unload forgets.
  // The note is the choice's status name (null without max_rmse).
  nlohmann::json resolve(Request& r, std::string& header);
  void annotate(const Request& r, const nlohmann::json& note, nlohmann::json& reply_header);

  // Blocks until nothing is queued or running, or the timeout passes; true when idle.
  bool wait_idle(std::chrono::milliseconds timeout);
  // The kept calibration of r's key (a copy), if any.
  std::optional<Calibration> calibration_of(const Request& r);
  size_t entries() const;
  size_t pending() const;
  uint64_t calibrations_run() const { return runs_.load(); }

 private:
  struct Job {
    std::string key, dataset;
    TransferFunction tf;
    std::optional<bool> shading;
  };
  struct Entry {
    std::string key, dataset;
    std::optional<Calibration> calibration;  // empty: failed
    std::array<int, 3> dims{0, 0, 0};
    Vec3 spacing{1, 1, 1};
  };
  void work();
  std::list<Entry>::iterator find_locked(const std::string& key);  // moves it to the front (most recent)
  // r's kept calibration, or null and why: unsupported, pending (not kept) or failed.
  const Entry* lookup_locked(const Request& r, EstimateStatus* why);
  void store_locked(Entry e);

  VolumeSource source_;
  EstimatorOptions options_;
  mutable std::mutex mu_;
  std::condition_variable cv_;
  std::list<Entry> entries_;   // most recently used first
  std::list<Job> pending_;     // oldest first
  std::string running_;        // key being calibrated
  std::string running_dataset_;  // its data set
  bool running_forgotten_ = false;  // its data set was forgotten meanwhile: the result is dropped
  std::atomic<bool> stop_{false};
  std::atomic<int> in_flight_{0};                    // requests resolve() saw that annotate() has not answered
  std::atomic<int64_t> last_activity_ns_{0};         // steady clock of the last resolve() or annotate()
  bool wait_until_quiet();                           // the worker, before each render; false: stop
  std::atomic<uint64_t> runs_{0};
  std::thread worker_;
};

}  // namespace sw
