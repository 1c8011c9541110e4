// voxkin.hpp: a header-only C++11 layer over voxkin.h.
//
// Move-only owners of the C handles (freed by their destructors), errors
// as voxkin::error exceptions carrying the library's message and status,
// std::string and std::vector in and out. Define VOXKIN_WITH_OPENCV before
// including it for cv::Mat overloads (8-bit single-channel masks, any
// row step).
//
// Thread-safety is the C ABI's: const objects (Rig, Carver, Solver,
// Volume, Frame) may be shared by threads; a Sequence, and a Carver while
// its options change, by one thread at a time.
#ifndef VOXKIN_HPP
#define VOXKIN_HPP

#include "voxkin.h"

#include <cstdint>
#include <memory>
#include <stdexcept>
#include <string>
#include <utility>
#include <vector>

#ifdef VOXKIN_WITH_OPENCV
#include <opencv2/core.hpp>
#endif

namespace voxkin {

/// A failed call: the status and the library's message.
class error : public std::runtime_error {
public:
  error(voxkin_status status, const std::string &message)
      : std::runtime_error(message), status_(status) {}
  voxkin_status status() const { return status_; }

private:
  voxkin_status status_;
};

/// The calling thread's last error message.
inline std::string last_error() {
  size_t n = voxkin_last_error(nullptr, 0);
  std::string s(n + 1, '\0');
  voxkin_last_error(&s[0], s.size());
  s.resize(n);
  return s;
}

/// Throws voxkin::error unless `s` is VOXKIN_STATUS_OK.
inline void check(voxkin_status s) {
  if (s != VOXKIN_STATUS_OK) throw error(s, last_error());
}

namespace detail {
template <typename T, void (*Free)(T *)> struct deleter {
  void operator()(T *p) const { Free(p); }
};
template <typename T, void (*Free)(T *)>
using owner = std::unique_ptr<T, deleter<T, Free>>;

/// Text by the C ABI's copy-out rule: ask the length, then copy.
template <typename F> std::string text(F f) {
  size_t needed = 0;
  check(f(nullptr, 0, &needed));
  std::string s(needed + 1, '\0');
  check(f(&s[0], s.size(), &needed));
  s.resize(needed);
  return s;
}
} // namespace detail

/// The options of one table ("solver", "sequence", "carver" or
/// "tracker") as JSON: key, accepted values, default and help of each.
inline std::string describe_options(const std::string &table) {
  return detail::text([&table](char *b, size_t l, size_t *n) { return voxkin_options_describe(table.c_str(), b, l, n); });
}

/// One frame's occupied voxels.
class Volume {
public:
  /// From `count` points (mm), `stride` doubles apart, on a lattice of
  /// `voxel_size` mm.
  static Volume from_points(const double *xyz, size_t count, size_t stride, double voxel_size) {
    voxkin_volume *v = nullptr;
    check(voxkin_volume_from_points(xyz, count, stride, voxel_size, &v));
    return Volume(v);
  }
  /// A PLY file (voxel_size <= 0: the file's own).
  static Volume read_ply(const std::string &path, double voxel_size = 0.0) {
    voxkin_volume *v = nullptr;
    check(voxkin_volume_read_ply(path.c_str(), voxel_size, &v));
    return Volume(v);
  }
  size_t size() const { return voxkin_volume_len(p_.get()); }
  /// Voxel centres, x y z per voxel (mm).
  std::vector<double> centres() const {
    std::vector<double> xyz(3 * size());
    size_t written = 0;
    check(voxkin_volume_centres(p_.get(), xyz.data(), size(), &written));
    xyz.resize(3 * written);
    return xyz;
  }
  /// Records the optical centres (x y z per camera, mm) of the cameras
  /// that carved the volume (a carver's own volumes carry them already).
  void set_viewpoints(const std::vector<double> &xyz) {
    if (xyz.size() % 3 != 0) {
      throw error(VOXKIN_STATUS_INVALID_ARGUMENT, "viewpoints: x y z per camera");
    }
    check(voxkin_volume_set_viewpoints(p_.get(), xyz.data(), xyz.size() / 3));
  }
  size_t viewpoint_count() const { return voxkin_volume_viewpoint_count(p_.get()); }
  const voxkin_volume *get() const { return p_.get(); }
  explicit Volume(voxkin_volume *v) : p_(v) {}

private:
  detail::owner<voxkin_volume, voxkin_volume_free> p_;
};

/// One solved frame (skeleton curve and frame model).
class Frame {
public:
  explicit Frame(voxkin_frame *f) : p_(f) {}
  size_t leaf_count() const { return voxkin_frame_leaf_count(p_.get()); }
  size_t node_count() const { return voxkin_frame_node_count(p_.get()); }
  const voxkin_frame *get() const { return p_.get(); }
  /// The frame as JSON text, to solve pass 1 in one process and push it in another.
  std::string serialize() const {
    const voxkin_frame *f = p_.get();
    return detail::text([f](char *b, size_t l, size_t *n) { return voxkin_frame_serialize(f, b, l, n); });
  }
  /// A frame from serialize()'s text (checked).
  static Frame deserialize(const std::string &text) {
    voxkin_frame *f = nullptr;
    check(voxkin_frame_deserialize(text.data(), text.size(), &f));
    return Frame(f);
  }

private:
  detail::owner<voxkin_frame, voxkin_frame_free> p_;
};

/// The per-frame NSS solver.
class Solver {
public:
  Solver() {
    voxkin_solver *s = nullptr;
    check(voxkin_solver_new(&s));
    p_.reset(s);
  }
  void set_option(const std::string &key, const std::string &value) {
    check(voxkin_solver_set_option(p_.get(), key.c_str(), value.c_str()));
  }
  /// An option's current value, in a form set_option accepts.
  std::string get_option(const std::string &key) const {
    const voxkin_solver *h = p_.get();
    return detail::text([h, &key](char *b, size_t l, size_t *n) { return voxkin_solver_get_option(h, key.c_str(), b, l, n); });
  }
  Frame solve(const Volume &v) const {
    voxkin_frame *f = nullptr;
    check(voxkin_solver_solve(p_.get(), v.get(), &f));
    return Frame(f);
  }

private:
  detail::owner<voxkin_solver, voxkin_solver_free> p_;
};

/// A calibrated rig.
class Rig {
public:
  /// A calibration file (mm_per_unit <= 0: the format's unit).
  static Rig load(const std::string &path, double mm_per_unit = 0.0) {
    voxkin_rig *r = nullptr;
    check(voxkin_rig_load(path.c_str(), mm_per_unit, &r));
    return Rig(r);
  }
  /// Cameras given in memory.
  static Rig from_cameras(const std::vector<voxkin_camera> &cameras) {
    voxkin_rig *r = nullptr;
    check(voxkin_rig_new(cameras.data(), cameras.size(), &r));
    return Rig(r);
  }
  size_t camera_count() const { return voxkin_rig_camera_count(p_.get()); }
  /// Camera `i`'s name (mask order).
  std::string camera_name(size_t i) const {
    const voxkin_rig *r = p_.get();
    return detail::text([r, i](char *b, size_t l, size_t *n) { return voxkin_rig_camera_name(r, i, b, l, n); });
  }
  /// Camera `i`'s image size {width, height}: its masks' size.
  std::pair<uint32_t, uint32_t> camera_size(size_t i) const {
    uint32_t w = 0, h = 0;
    check(voxkin_rig_camera_size(p_.get(), i, &w, &h));
    return std::make_pair(w, h);
  }
  const voxkin_rig *get() const { return p_.get(); }

private:
  explicit Rig(voxkin_rig *r) : p_(r) {}
  detail::owner<voxkin_rig, voxkin_rig_free> p_;
};

/// The carver of one rig and grid.
class Carver {
public:
  /// bounds = {x0, y0, z0, x1, y1, z1} (mm).
  Carver(const Rig &rig, const double bounds[6], double voxel_size, unsigned min_views = 0,
         unsigned char threshold = 127) {
    voxkin_carver *c = nullptr;
    check(voxkin_carver_new(rig.get(), bounds, voxel_size, min_views, threshold, &c));
    p_.reset(c);
  }
  void set_option(const std::string &key, const std::string &value) {
    check(voxkin_carver_set_option(p_.get(), key.c_str(), value.c_str()));
  }
  /// An option's current value, in a form set_option accepts.
  std::string get_option(const std::string &key) const {
    const voxkin_carver *h = p_.get();
    return detail::text([h, &key](char *b, size_t l, size_t *n) { return voxkin_carver_get_option(h, key.c_str(), b, l, n); });
  }
  /// One mask per camera, in rig order.
  Volume carve(const std::vector<voxkin_mask> &masks) const {
    voxkin_volume *v = nullptr;
    check(voxkin_carver_carve(p_.get(), masks.data(), masks.size(), &v));
    return Volume(v);
  }
#ifdef VOXKIN_WITH_OPENCV
  /// 8-bit single-channel masks (any row step), one per camera.
  Volume carve(const std::vector<cv::Mat> &masks) const {
    std::vector<voxkin_mask> views;
    views.reserve(masks.size());
    for (const cv::Mat &m : masks) {
      if (m.type() != CV_8UC1) throw error(VOXKIN_STATUS_INVALID_ARGUMENT, "masks must be CV_8UC1");
      voxkin_mask v;
      v.data = m.data;
      v.width = static_cast<size_t>(m.cols);
      v.height = static_cast<size_t>(m.rows);
      v.stride = m.step[0];
      views.push_back(v);
    }
    return carve(views);
  }
#endif

  const voxkin_carver *get() const { return p_.get(); }

private:
  detail::owner<voxkin_carver, voxkin_carver_free> p_;
};

/// The sequence normaliser and motion.
class Sequence {
public:
  /// cutoff_hz <= 0 turns the low-pass filter off.
  Sequence(double fps, double cutoff_hz = 6.0) {
    voxkin_sequence *s = nullptr;
    check(voxkin_sequence_new(fps, cutoff_hz, &s));
    p_.reset(s);
  }
  void set_option(const std::string &key, const std::string &value) {
    check(voxkin_sequence_set_option(p_.get(), key.c_str(), value.c_str()));
  }
  /// An option's current value, in a form set_option accepts.
  std::string get_option(const std::string &key) const {
    const voxkin_sequence *h = p_.get();
    return detail::text([h, &key](char *b, size_t l, size_t *n) { return voxkin_sequence_get_option(h, key.c_str(), b, l, n); });
  }
  void push(const Frame &f) { check(voxkin_sequence_push(p_.get(), f.get())); }
  /// A frame that could not be solved (interpolated and flagged).
  void push_unsolved() { check(voxkin_sequence_push(p_.get(), nullptr)); }
  size_t frame_count() const { return voxkin_sequence_frame_count(p_.get()); }
  /// Runs passes 2-4 on the frames pushed so far.
  void finish() { check(voxkin_sequence_finish(p_.get())); }
  /// The finished motion as BVH text.
  std::string bvh(double mm_per_unit = 1000.0) const {
    const voxkin_sequence *s = p_.get();
    return detail::text(
        [s, mm_per_unit](char *b, size_t l, size_t *n) { return voxkin_sequence_bvh(s, mm_per_unit, b, l, n); });
  }
  void write_bvh(const std::string &path, double mm_per_unit = 1000.0) const {
    check(voxkin_sequence_write_bvh(p_.get(), path.c_str(), mm_per_unit));
  }
  /// Runs the passes and writes the acquired body model (JSON), for
  /// Tracker and the "body_model" option of later takes.
  void write_model(const std::string &path) const { check(voxkin_sequence_write_model(p_.get(), path.c_str())); }
  /// The finished sequence's sidecar JSON (what `voxkin solve` writes).
  std::string sidecar(double mm_per_unit = 1000.0) const {
    const voxkin_sequence *s = p_.get();
    return detail::text(
        [s, mm_per_unit](char *b, size_t l, size_t *n) { return voxkin_sequence_sidecar(s, mm_per_unit, b, l, n); });
  }
  void write_sidecar(const std::string &path, double mm_per_unit = 1000.0) const {
    check(voxkin_sequence_write_sidecar(p_.get(), path.c_str(), mm_per_unit));
  }
  /// Progress of finish/write_bvh/write_model: `callback(user_data, stage,
  /// done, total)` returns non-zero to cancel (the call then throws
  /// voxkin::error with VOXKIN_STATUS_CANCELLED); nullptr removes it.
  void set_progress(voxkin_progress_fn callback, void *user_data) {
    check(voxkin_sequence_set_progress(p_.get(), callback, user_data));
  }
  size_t joint_count() const { return voxkin_sequence_joint_count(p_.get()); }
  std::string joint_name(size_t j) const {
    const voxkin_sequence *s = p_.get();
    return detail::text([s, j](char *b, size_t l, size_t *n) { return voxkin_sequence_joint_name(s, j, b, l, n); });
  }
  /// Parent of every joint (-1 at the root).
  std::vector<int64_t> joint_parents() const {
    std::vector<int64_t> p(joint_count());
    check(voxkin_sequence_joint_parents(p_.get(), p.data(), p.size()));
    return p;
  }
  /// World joint positions (x y z per joint, mm) of frame `f`.
  std::vector<double> positions(size_t f) const {
    std::vector<double> xyz(3 * joint_count());
    check(voxkin_sequence_pose(p_.get(), f, xyz.data(), nullptr, joint_count()));
    return xyz;
  }
  /// Local joint rotations (w x y z per joint) of frame `f`.
  std::vector<double> rotations(size_t f) const {
    std::vector<double> wxyz(4 * joint_count());
    check(voxkin_sequence_pose(p_.get(), f, nullptr, wxyz.data(), joint_count()));
    return wxyz;
  }

private:
  detail::owner<voxkin_sequence, voxkin_sequence_free> p_;
};

/// Live tracking of an acquired body model, one volume per call.
class Tracker {
public:
  /// The model written by Sequence::write_model or `voxkin solve --model-out`.
  explicit Tracker(const std::string &model_path) {
    voxkin_tracker *t = nullptr;
    check(voxkin_tracker_new(model_path.c_str(), &t));
    p_.reset(t);
  }
  void set_option(const std::string &key, const std::string &value) {
    check(voxkin_tracker_set_option(p_.get(), key.c_str(), value.c_str()));
  }
  /// An option's current value, in a form set_option accepts.
  std::string get_option(const std::string &key) const {
    const voxkin_tracker *h = p_.get();
    return detail::text([h, &key](char *b, size_t l, size_t *n) { return voxkin_tracker_get_option(h, key.c_str(), b, l, n); });
  }
  size_t joint_count() const { return voxkin_tracker_joint_count(p_.get()); }
  std::string joint_name(size_t j) const {
    const voxkin_tracker *t = p_.get();
    return detail::text([t, j](char *b, size_t l, size_t *n) { return voxkin_tracker_joint_name(t, j, b, l, n); });
  }
  /// The next frame: world joint positions (x y z per joint, mm, Y-up) and
  /// local rotations (w x y z per joint) into the vectors, resized.
  voxkin_track_quality track(const Volume &v, std::vector<double> &xyz, std::vector<double> &wxyz) {
    const size_t n = joint_count();
    xyz.resize(3 * n);
    wxyz.resize(4 * n);
    voxkin_track_quality q;
    check(voxkin_tracker_track(p_.get(), v.get(), xyz.data(), wxyz.data(), n, &q));
    return q;
  }
  /// Carves one mask per camera (rig order) with `carver` and tracks the volume.
  voxkin_track_quality track(const Carver &carver, const std::vector<voxkin_mask> &masks, std::vector<double> &xyz,
                             std::vector<double> &wxyz) {
    const size_t n = joint_count();
    xyz.resize(3 * n);
    wxyz.resize(4 * n);
    voxkin_track_quality q;
    check(voxkin_tracker_track_masks(p_.get(), carver.get(), masks.data(), masks.size(), xyz.data(), wxyz.data(), n,
                                     &q));
    return q;
  }
  void reset() { check(voxkin_tracker_reset(p_.get())); }

private:
  detail::owner<voxkin_tracker, voxkin_tracker_free> p_;
};

} // namespace voxkin

#endif // VOXKIN_HPP
