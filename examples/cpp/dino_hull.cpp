// voxkin from C++ with OpenCV: silhouettes segmented by OpenCV from real
// calibrated views (Middlebury dinoSparseRing, 16 cameras on a ring), carved
// by voxkin, checked against the data set's documented bounding box, then
// solved and written as a one-frame BVH.
//
// The pattern is that of a capture rig: images arrive as cv::Mat, the masks
// are handed to voxkin as strided views without copying (here each mask
// lives inside a wider canvas, so its row step is larger than its width),
// through the C++ layer include/voxkin.hpp (owners freed by their
// destructors, errors as voxkin::error). The camera order, which is mask
// order, comes from the rig itself.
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
#include <stdexcept>
#include <string>
#include <vector>

#define VOXKIN_WITH_OPENCV
#include "voxkin.hpp"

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

    const voxkin::Rig rig = voxkin::Rig::load(dir + "/dinoSR_par.txt");
    const size_t cameras = rig.camera_count();
    // Images in rig order: each camera is named after its image (the par
    // file's name without its extension); the good silhouettes are listed
    // by the data set.
    std::vector<std::string> names;
    for (size_t c = 0; c < cameras; c++) names.push_back(rig.camera_name(c) + ".png");
    std::set<std::string> good;
    {
        std::ifstream list(dir + "/dinoSR_good_silhouette_images.txt");
        std::string name;
        while (list >> name) good.insert(name);
    }

    // One mask per camera, each inside a canvas 64 bytes wider than the
    // image: voxkin reads it through its row step. A view without a good
    // silhouette votes foreground everywhere (it carves nothing away).
    std::vector<cv::Mat> canvases, masks;
    for (const auto &name : names) {
        cv::Mat img = cv::imread(dir + "/" + name, cv::IMREAD_COLOR);
        if (img.empty()) throw std::runtime_error("cannot read " + dir + "/" + name);
        cv::Mat m = good.count(name) ? silhouette(img) : cv::Mat(img.size(), CV_8UC1, cv::Scalar(255));
        canvases.emplace_back(img.rows, img.cols + 64, CV_8UC1, cv::Scalar(0));
        masks.push_back(canvases.back()(cv::Rect(0, 0, img.cols, img.rows)));
        m.copyTo(masks.back());
    }

    // The documented tight box (m), padded by 10 mm; 80 voxels across x.
    const std::array<double, 3> lo = {-61.897, -18.874, -57.845}, hi = {10.897, 68.227, 15.495};
    const double bounds[6] = {lo[0] - 10, lo[1] - 10, lo[2] - 10, hi[0] + 10, hi[1] + 10, hi[2] + 10};
    const double size = (bounds[3] - bounds[0]) / 80.0;
    const voxkin::Carver carver(rig, bounds, size);
    const voxkin::Volume volume = carver.carve(masks);

    const std::vector<double> xyz = volume.centres();
    const size_t written = xyz.size() / 3;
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
    const voxkin::Solver solver;
    try {
        const voxkin::Frame frame = solver.solve(volume);
        std::printf("skeleton: %zu nodes, %zu leaves\n", frame.node_count(), frame.leaf_count());
        if (argc > 2) {
            voxkin::Sequence seq(30.0, 0.0);
            seq.push(frame);
            seq.write_bvh(argv[2], 1.0);
            std::cout << "wrote " << argv[2] << "\n";
        }
    } catch (const voxkin::error &e) {
        if (e.status() != VOXKIN_STATUS_SOLVE) throw;
        std::cout << "no skeleton: " << e.what() << "\n";
    }
    return 0;
} catch (const std::exception &e) {
    std::cerr << "error: " << e.what() << "\n";
    return 1;
}
