// voxkin from C++ with OpenCV: silhouettes segmented by OpenCV from real
// calibrated views (Middlebury dinoSparseRing, 16 cameras on a ring), carved
// by voxkin, checked against the data set's documented bounding box, then
// solved and written as a one-frame BVH.
//
// The pattern is that of a capture rig: images arrive as cv::Mat, the masks
// are handed to voxkin as strided views without copying (here each mask
// lives inside a wider canvas, so its row step is larger than its width),
// and voxkin's handles live in std::unique_ptr with their _free functions.
//
// Build (after `cargo build --release`; one line):
//   g++ -std=c++17 -Wall -Wextra -Werror -Iinclude -I/usr/include/opencv4
//       examples/cpp/dino_hull.cpp target/release/libvoxkin.a
//       -lopencv_imgcodecs -lopencv_imgproc -lopencv_core -lm -lpthread -ldl -o dino_hull
// Run:
//   ./dino_hull ../shared/data/multiview/middlebury_dinoSparseRing [out.bvh]
#include <opencv2/core.hpp>
#include <opencv2/imgcodecs.hpp>
#include <opencv2/imgproc.hpp>

#include <algorithm>
#include <array>
#include <cmath>
#include <cstdio>
#include <fstream>
#include <iostream>
#include <memory>
#include <set>
#include <sstream>
#include <stdexcept>
#include <string>
#include <vector>

#include "voxkin.h"

namespace vk {

// A failed voxkin call, with the library's message.
struct Error : std::runtime_error {
    voxkin_status status;
    Error(const std::string &what, voxkin_status s) : std::runtime_error(what), status(s) {}
};

void check(voxkin_status s, const std::string &what) {
    if (s == VOXKIN_STATUS_OK) return;
    std::vector<char> buf(voxkin_last_error(nullptr, 0) + 1);
    voxkin_last_error(buf.data(), buf.size());
    throw Error(what + ": " + buf.data(), s);
}

template <class T, void (*Free)(T *)>
struct Deleter {
    void operator()(T *p) const { Free(p); }
};
using Rig = std::unique_ptr<voxkin_rig, Deleter<voxkin_rig, voxkin_rig_free>>;
using Carver = std::unique_ptr<voxkin_carver, Deleter<voxkin_carver, voxkin_carver_free>>;
using Volume = std::unique_ptr<voxkin_volume, Deleter<voxkin_volume, voxkin_volume_free>>;
using Solver = std::unique_ptr<voxkin_solver, Deleter<voxkin_solver, voxkin_solver_free>>;
using Frame = std::unique_ptr<voxkin_frame, Deleter<voxkin_frame, voxkin_frame_free>>;
using Sequence = std::unique_ptr<voxkin_sequence, Deleter<voxkin_sequence, voxkin_sequence_free>>;

// A cv::Mat of 8-bit pixels as a borrowed voxkin mask (no copy).
voxkin_mask view(const cv::Mat &m) {
    if (m.type() != CV_8UC1) throw std::invalid_argument("masks must be CV_8UC1");
    return voxkin_mask{m.data, static_cast<size_t>(m.cols), static_cast<size_t>(m.rows), m.step};
}

}  // namespace vk

// The silhouette recipe of the data set's README: any channel above 0.19,
// dilated by 10 pixels, eroded by 7.
static cv::Mat silhouette(const cv::Mat &bgr) {
    std::vector<cv::Mat> ch;
    cv::split(bgr, ch);
    cv::Mat brightest = cv::max(cv::max(ch[0], ch[1]), ch[2]);
    cv::Mat mask;
    cv::threshold(brightest, mask, 0.19 * 255.0, 255, cv::THRESH_BINARY);
    cv::dilate(mask, mask, cv::getStructuringElement(cv::MORPH_RECT, cv::Size(21, 21)));
    cv::erode(mask, mask, cv::getStructuringElement(cv::MORPH_RECT, cv::Size(15, 15)));
    return mask;
}

int main(int argc, char **argv) try {
    if (argc < 2) {
        std::cerr << "usage: " << argv[0] << " DINO_DIR [OUT.bvh]\n";
        return 2;
    }
    const std::string dir = argv[1];
    std::cout << "voxkin " << voxkin_version() << ", OpenCV " << CV_VERSION << "\n";

    voxkin_rig *rig_raw = nullptr;
    vk::check(voxkin_rig_load((dir + "/dinoSR_par.txt").c_str(), 0.0, &rig_raw), "rig");
    vk::Rig rig(rig_raw);
    const size_t cameras = voxkin_rig_camera_count(rig.get());

    // Camera names in rig order are the par file's lines; the good
    // silhouettes are listed by the data set.
    std::vector<std::string> names;
    {
        std::ifstream par(dir + "/dinoSR_par.txt");
        std::string line;
        std::getline(par, line);  // the camera count
        while (std::getline(par, line)) {
            std::istringstream words(line);
            std::string name;
            if (words >> name) names.push_back(name);
        }
    }
    std::set<std::string> good;
    {
        std::ifstream list(dir + "/dinoSR_good_silhouette_images.txt");
        std::string name;
        while (list >> name) good.insert(name);
    }
    if (names.size() != cameras) throw std::runtime_error("par file and rig disagree");

    // One mask per camera, each inside a canvas 64 bytes wider than the
    // image: voxkin reads it through its row step. A view without a good
    // silhouette votes foreground everywhere (it carves nothing away).
    std::vector<cv::Mat> canvases, masks;
    std::vector<voxkin_mask> views;
    for (const auto &name : names) {
        cv::Mat img = cv::imread(dir + "/" + name, cv::IMREAD_COLOR);
        if (img.empty()) throw std::runtime_error("cannot read " + dir + "/" + name);
        cv::Mat m = good.count(name) ? silhouette(img) : cv::Mat(img.size(), CV_8UC1, cv::Scalar(255));
        canvases.emplace_back(img.rows, img.cols + 64, CV_8UC1, cv::Scalar(0));
        masks.push_back(canvases.back()(cv::Rect(0, 0, img.cols, img.rows)));
        m.copyTo(masks.back());
    }
    for (const auto &m : masks) views.push_back(vk::view(m));

    // The documented tight box (m), padded by 10 mm; 80 voxels across x.
    const std::array<double, 3> lo = {-61.897, -18.874, -57.845}, hi = {10.897, 68.227, 15.495};
    const double bounds[6] = {lo[0] - 10, lo[1] - 10, lo[2] - 10, hi[0] + 10, hi[1] + 10, hi[2] + 10};
    const double size = (bounds[3] - bounds[0]) / 80.0;
    voxkin_carver *carver_raw = nullptr;
    vk::check(voxkin_carver_new(rig.get(), bounds, size, 0, 127, &carver_raw), "carver");
    vk::Carver carver(carver_raw);
    voxkin_volume *vol_raw = nullptr;
    vk::check(voxkin_carver_carve(carver.get(), views.data(), views.size(), &vol_raw), "carve");
    vk::Volume volume(vol_raw);

    const size_t n = voxkin_volume_len(volume.get());
    std::vector<double> xyz(3 * n);
    size_t written = 0;
    vk::check(voxkin_volume_centres(volume.get(), xyz.data(), n, &written), "centres");
    std::array<double, 3> mn = {INFINITY, INFINITY, INFINITY}, mx = {-INFINITY, -INFINITY, -INFINITY};
    for (size_t i = 0; i < written; i++)
        for (int a = 0; a < 3; a++) {
            mn[a] = std::min(mn[a], xyz[3 * i + a] - size / 2);
            mx[a] = std::max(mx[a], xyz[3 * i + a] + size / 2);
        }
    std::printf("%zu cameras (%zu good silhouettes), %zu voxels of %.3f mm\n", cameras, good.size(),
                written, size);
    std::printf("hull x %.1f..%.1f  y %.1f..%.1f  z %.1f..%.1f mm\n", mn[0], mx[0], mn[1], mx[1], mn[2],
                mx[2]);
    // Like the Rust test: within one voxel of the documented box in x and z
    // (in y the object leaves some views' fields of view).
    bool ok = written > 0;
    for (int a : {0, 2}) ok = ok && std::fabs(mn[a] - lo[a]) <= size && std::fabs(mx[a] - hi[a]) <= size;
    if (!ok) {
        std::cerr << "the hull misses the documented bounding box\n";
        return 1;
    }

    // One frame through the NSS solver and the sequence passes.
    voxkin_solver *solver_raw = nullptr;
    vk::check(voxkin_solver_new(&solver_raw), "solver");
    vk::Solver solver(solver_raw);
    voxkin_frame *frame_raw = nullptr;
    voxkin_status st = voxkin_solver_solve(solver.get(), volume.get(), &frame_raw);
    if (st != VOXKIN_STATUS_OK) {
        try {
            vk::check(st, "solve");
        } catch (const vk::Error &e) {
            std::cout << "no skeleton: " << e.what() << "\n";
        }
        return 0;
    }
    vk::Frame frame(frame_raw);
    std::printf("skeleton: %zu nodes, %zu leaves\n", voxkin_frame_node_count(frame.get()),
                voxkin_frame_leaf_count(frame.get()));
    if (argc > 2) {
        voxkin_sequence *seq_raw = nullptr;
        vk::check(voxkin_sequence_new(30.0, 0.0, &seq_raw), "sequence");
        vk::Sequence seq(seq_raw);
        vk::check(voxkin_sequence_push(seq.get(), frame.get()), "push");
        vk::check(voxkin_sequence_write_bvh(seq.get(), argv[2], 1.0), "write");
        std::cout << "wrote " << argv[2] << "\n";
    }
    return 0;
} catch (const std::exception &e) {
    std::cerr << "error: " << e.what() << "\n";
    return 1;
}
