// voxkin in a capture rig's loop: one video per calibrated camera read with
// cv::VideoCapture, each segmented by its own cv::BackgroundSubtractorMOG2,
// the masks streamed frame by frame into the carver, the solver and the
// sequence, then the BVH and its sidecar written.
//
// Background: MOG2 learns from what it sees, so a person who never leaves
// the view would be learnt into the background. Each camera's model is
// first trained on the per-pixel temporal median of frames sampled over
// the whole video (a walking person covers any pixel in few of them), and
// then only adapts slowly. MOG2 marks shadows 127: the carver's threshold
// 127 counts them as background. Masks smaller than the calibrated image
// (a 1080-row video of a 1088-row calibration) are padded with background.
//
// Build: cmake -S examples/cpp -B build -DCMAKE_PREFIX_PATH=PREFIX && cmake --build build
// Run (Pose2Sim's demo; videos in the rig's camera order):
//   ./video_capture --up z --fps 60 --bounds -2000,-2000,-50,2000,2000,2100 --voxel 20 \
//       Calib_scene.toml out.bvh cam01.mp4 cam02.mp4 cam03.mp4 cam04.mp4
#include <opencv2/core.hpp>
#include <opencv2/imgcodecs.hpp>
#include <opencv2/imgproc.hpp>
#include <opencv2/video/background_segm.hpp>
#include <opencv2/videoio.hpp>

#include <algorithm>
#include <cstdio>
#include <cstdlib>
#include <filesystem>
#include <sstream>
#include <string>
#include <vector>

#define VOXKIN_WITH_OPENCV
#include "voxkin.hpp"

static int usage() {
  std::fprintf(stderr,
               "usage: video_capture [--up y|z] [--fps F] [--voxel MM] [--min-views K] [--masks-out DIR]\n"
               "                     --bounds X0,Y0,Z0,X1,Y1,Z1 CALIB OUT.bvh VIDEO...\n"
               "  one VIDEO per camera, in the rig's camera order\n");
  return 2;
}

// Per-pixel median of `frames` (8-bit, 3 channels).
static cv::Mat temporal_median(const std::vector<cv::Mat> &frames) {
  cv::Mat out(frames[0].size(), frames[0].type());
  std::vector<uchar> v(frames.size());
  const size_t n = frames.size(), mid = n / 2;
  for (int y = 0; y < out.rows; ++y) {
    for (int x = 0; x < out.cols * 3; ++x) {
      for (size_t i = 0; i < n; ++i) v[i] = frames[i].ptr<uchar>(y)[x];
      std::nth_element(v.begin(), v.begin() + mid, v.end());
      out.ptr<uchar>(y)[x] = v[mid];
    }
  }
  return out;
}

// The background of one video: the median of up to 25 frames spread over it.
static cv::Mat background_of(const std::string &path) {
  cv::VideoCapture cap(path);
  if (!cap.isOpened()) throw std::runtime_error("cannot open " + path);
  const double count = cap.get(cv::CAP_PROP_FRAME_COUNT);
  const int step = std::max(1, static_cast<int>(count / 25));
  std::vector<cv::Mat> samples;
  cv::Mat f;
  for (int i = 0; cap.read(f); ++i)
    if (i % step == 0) samples.push_back(f.clone());
  if (samples.empty()) throw std::runtime_error(path + ": no frames");
  return temporal_median(samples);
}

// A silhouette from MOG2's output: foreground (255) only (shadows, 127,
// and specks go), gaps closed, the blobs of at least a tenth of the
// largest's area kept and their holes filled (a shirt the colour of the
// wall leaves holes; a carved hull must not inherit them).
static cv::Mat silhouette(const cv::Mat &fg, const cv::Mat &open_kernel, const cv::Mat &close_kernel) {
  cv::Mat m;
  cv::threshold(fg, m, 127, 255, cv::THRESH_BINARY);
  cv::morphologyEx(m, m, cv::MORPH_OPEN, open_kernel);
  cv::morphologyEx(m, m, cv::MORPH_CLOSE, close_kernel);
  std::vector<std::vector<cv::Point>> contours;
  cv::findContours(m, contours, cv::RETR_EXTERNAL, cv::CHAIN_APPROX_SIMPLE);
  double largest = 0.0;
  for (const auto &c : contours) largest = std::max(largest, cv::contourArea(c));
  cv::Mat out = cv::Mat::zeros(m.size(), CV_8UC1);
  for (size_t i = 0; i < contours.size(); ++i)
    if (cv::contourArea(contours[i]) >= 0.1 * largest)
      cv::drawContours(out, contours, static_cast<int>(i), cv::Scalar(255), cv::FILLED);
  return out;
}

int main(int argc, char **argv) {
  std::string up = "y", bounds_arg, masks_out;
  double fps = 30.0, voxel = 20.0;
  unsigned min_views = 0;
  std::vector<std::string> pos;
  for (int i = 1; i < argc; ++i) {
    std::string a = argv[i];
    auto next = [&]() -> std::string {
      if (i + 1 >= argc) std::exit(usage());
      return argv[++i];
    };
    if (a == "--up") up = next();
    else if (a == "--fps") fps = std::atof(next().c_str());
    else if (a == "--voxel") voxel = std::atof(next().c_str());
    else if (a == "--min-views") min_views = static_cast<unsigned>(std::atoi(next().c_str()));
    else if (a == "--bounds") bounds_arg = next();
    else if (a == "--masks-out") masks_out = next();
    else pos.push_back(a);
  }
  double bounds[6];
  {
    std::stringstream ss(bounds_arg);
    std::string item;
    int k = 0;
    while (k < 6 && std::getline(ss, item, ',')) bounds[k++] = std::atof(item.c_str());
    if (k != 6 || pos.size() < 4) return usage();
  }
  const std::string calib = pos[0], out = pos[1];
  const std::vector<std::string> videos(pos.begin() + 2, pos.end());
  try {
    voxkin::Rig rig = voxkin::Rig::load(calib);
    if (rig.camera_count() != videos.size()) {
      std::fprintf(stderr, "video_capture: the rig has %zu cameras, %zu videos given\n", rig.camera_count(),
                   videos.size());
      return 2;
    }
    voxkin::Carver carver(rig, bounds, voxel, min_views, 127);
    voxkin::Solver solver;
    voxkin::Sequence seq(fps);
    seq.set_option("up", up);

    std::vector<std::pair<uint32_t, uint32_t>> sizes;
    for (size_t c = 0; c < videos.size(); ++c) sizes.push_back(rig.camera_size(c));
    std::vector<cv::VideoCapture> caps;
    std::vector<cv::Ptr<cv::BackgroundSubtractorMOG2>> mog;
    for (size_t c = 0; c < videos.size(); ++c) {
      std::printf("camera %s <- %s\n", rig.camera_name(c).c_str(), videos[c].c_str());
      cv::Mat bg = background_of(videos[c]);
      cv::Ptr<cv::BackgroundSubtractorMOG2> m = cv::createBackgroundSubtractorMOG2(500, 16.0, true);
      cv::Mat ignored;
      for (int k = 0; k < 30; ++k) m->apply(bg, ignored, 1.0 / (k + 1));
      mog.push_back(m);
      caps.emplace_back(videos[c]);
    }
    size_t frames = 0, unsolved = 0, voxels = 0;
    const cv::Mat open_kernel = cv::getStructuringElement(cv::MORPH_ELLIPSE, cv::Size(5, 5));
    const cv::Mat close_kernel = cv::getStructuringElement(cv::MORPH_ELLIPSE, cv::Size(21, 21));
    for (;;) {
      std::vector<cv::Mat> masks(videos.size());
      bool more = true;
      for (size_t c = 0; c < videos.size() && more; ++c) {
        cv::Mat img, fg;
        if (!caps[c].read(img)) {
          more = false;
          break;
        }
        mog[c]->apply(img, fg, 0.002);
        masks[c] = silhouette(fg, open_kernel, close_kernel);
      }
      if (!more) break;
      // Each mask at its camera's calibrated size: padded with background
      // when the video is smaller; a larger video is an error.
      for (size_t c = 0; c < masks.size(); ++c) {
        const int w = static_cast<int>(sizes[c].first), h = static_cast<int>(sizes[c].second);
        if (masks[c].cols > w || masks[c].rows > h) {
          std::fprintf(stderr, "video_capture: %s is %dx%d, larger than its camera's %dx%d\n", videos[c].c_str(),
                       masks[c].cols, masks[c].rows, w, h);
          return 1;
        }
        if (masks[c].cols < w || masks[c].rows < h)
          cv::copyMakeBorder(masks[c], masks[c], 0, h - masks[c].rows, 0, w - masks[c].cols, cv::BORDER_CONSTANT,
                             cv::Scalar(0));
      }
      if (!masks_out.empty()) {
        char name[32];
        std::snprintf(name, sizeof name, "%04zu.png", frames);
        for (size_t c = 0; c < masks.size(); ++c) {
          // DIR/<camera>/<frame>.png, the layout `voxkin carve` reads.
          const std::string dir = masks_out + "/" + rig.camera_name(c);
          if (frames == 0) std::filesystem::create_directories(dir);
          cv::imwrite(dir + "/" + name, masks[c]);
        }
      }
      try {
        voxkin::Volume v = carver.carve(masks);
        voxels += v.size();
        voxkin::Frame f = solver.solve(v);
        seq.push(f);
      } catch (const voxkin::error &e) {
        // An empty or unsolvable hull: the frame is interpolated and flagged.
        if (e.status() != VOXKIN_STATUS_SOLVE) throw;
        seq.push_unsolved();
        ++unsolved;
      }
      ++frames;
    }
    if (frames == 0) {
      std::fprintf(stderr, "video_capture: no frames read\n");
      return 1;
    }
    seq.finish();
    seq.write_bvh(out, 1000.0);
    const std::string side = out.substr(0, out.rfind('.')) + ".json";
    seq.write_sidecar(side, 1000.0);
    std::printf("%zu frames (%zu unsolved), %.0f voxels a frame, %zu joints; wrote %s and %s\n", frames, unsolved,
                static_cast<double>(voxels) / static_cast<double>(frames), seq.joint_count(), out.c_str(),
                side.c_str());
  } catch (const std::exception &e) {
    std::fprintf(stderr, "video_capture: %s\n", e.what());
    return 1;
  }
  return 0;
}
