// Drives the C++ layer (include/voxkin.hpp) over PLY frames: solver,
// sequence, finish, the BVH and poses in memory, and an error as an
// exception carrying the library's message. Run by .ci/run:
//   raii OUT.bvh FRAME.ply...
#include "voxkin.hpp"

#include <cmath>
#include <cstdio>
#include <fstream>

static int fail(const char *what) {
  std::fprintf(stderr, "raii: %s\n", what);
  return 1;
}

int main(int argc, char **argv) {
  if (argc < 3) return fail("usage: raii OUT.bvh FRAME.ply...");
  try {
    voxkin::Rig::load("no/such/calibration.toml");
    return fail("loading a missing calibration did not throw");
  } catch (const voxkin::error &e) {
    if (e.status() != VOXKIN_STATUS_IO || std::string(e.what()).find("no/such/calibration.toml") == std::string::npos)
      return fail("the error does not name the file");
  }
  try {
    voxkin::Solver solver;
    voxkin::Sequence seq(30.0);
    // Options by name: set, read back, refused values leave them as they were.
    solver.set_option("shells", "24");
    if (solver.get_option("shells") != "24") return fail("get_option");
    try {
      solver.set_option("shells", "1");
      return fail("shells 1 was accepted");
    } catch (const voxkin::error &e) {
      if (e.status() != VOXKIN_STATUS_INVALID_ARGUMENT || solver.get_option("shells") != "24")
        return fail("a refused option changed the solver");
    }
    solver.set_option("shells", "25");
    if (seq.get_option("cutoff_hz") != "6") return fail("sequence get_option");
    if (voxkin::describe_options("carver").find("\"min_seen\"") == std::string::npos) return fail("describe");
    for (int i = 2; i < argc; ++i) {
      voxkin::Volume v = voxkin::Volume::read_ply(argv[i]);
      voxkin::Frame solved = solver.solve(v);
      // Every frame goes through its text form, as between processes.
      voxkin::Frame f = voxkin::Frame::deserialize(solved.serialize());
      if (f.node_count() != solved.node_count()) return fail("a frame's text round trip");
      seq.push(f);
    }
    // A callback that cancels at the first tracked frame: finish throws
    // VOXKIN_STATUS_CANCELLED and keeps nothing; without it, it runs.
    int calls = 0;
    seq.set_progress(
        [](void *user, const char *stage, size_t done, size_t) -> int32_t {
          ++*static_cast<int *>(user);
          return std::string(stage) == "track" && done > 0;
        },
        &calls);
    try {
      seq.finish();
      return fail("a cancelling callback did not cancel");
    } catch (const voxkin::error &e) {
      if (e.status() != VOXKIN_STATUS_CANCELLED || calls < 5 || seq.joint_count() != 0) return fail("cancel");
    }
    seq.set_progress(nullptr, nullptr);
    seq.finish();
    std::string bvh = seq.bvh(1.0);  // mm, as the C example: CI compares the two
    std::string side = seq.sidecar(1000.0);
    if (side.find("\"joint_positions_mm\"") == std::string::npos) return fail("sidecar");
    if (bvh.compare(0, 9, "HIERARCHY") != 0) return fail("the BVH does not start with HIERARCHY");
    std::ofstream(argv[1]) << bvh;
    size_t n = seq.joint_count();
    std::vector<int64_t> parents = seq.joint_parents();
    if (n < 2 || parents.size() != n || parents[0] != -1) return fail("joints");
    if (bvh.find("ROOT " + seq.joint_name(0)) == std::string::npos) return fail("root name");
    for (size_t t = 0; t < seq.frame_count(); ++t) {
      std::vector<double> q = seq.rotations(t);
      for (size_t j = 0; j < n; ++j) {
        double norm = q[4 * j] * q[4 * j] + q[4 * j + 1] * q[4 * j + 1] + q[4 * j + 2] * q[4 * j + 2] +
                      q[4 * j + 3] * q[4 * j + 3];
        if (std::fabs(norm - 1.0) > 1e-9) return fail("a rotation is not a unit quaternion");
      }
      if (seq.positions(t).size() != 3 * n) return fail("positions");
    }
    // The acquired model, tracked live over the same frames.
    const std::string model = std::string(argv[1]) + ".model.json";
    seq.write_model(model);
    voxkin::Tracker tracker(model);
    if (tracker.joint_count() != n || tracker.joint_name(0) != seq.joint_name(0)) return fail("tracker joints");
    std::vector<double> xyz, wxyz;
    for (int i = 2; i < argc; ++i) {
      voxkin_track_quality q = tracker.track(voxkin::Volume::read_ply(argv[i]), xyz, wxyz);
      if (xyz.size() != 3 * n || q.predicted || !(q.coverage > 0.5)) return fail("live tracking");
    }
    // Moves keep one owner.
    voxkin::Sequence moved(std::move(seq));
    if (moved.joint_count() != n) return fail("move");
    std::printf("raii: %zu frames, %zu joints, BVH of %zu bytes\n", moved.frame_count(), n, bvh.size());
  } catch (const voxkin::error &e) {
    std::fprintf(stderr, "raii: voxkin error %d: %s\n", static_cast<int>(e.status()), e.what());
    return 1;
  }
  return 0;
}
