#include "plots.h"

#include <stdexcept>

#ifdef BLA_HAVE_OPENCV
#include <opencv2/core.hpp>
#include <opencv2/imgcodecs.hpp>
#include <opencv2/imgproc.hpp>
#endif

namespace bla::tools {

#ifdef BLA_HAVE_OPENCV
namespace {

// A colour-blind-safe palette (Okabe-Ito), BGR.
const cv::Scalar kPalette[] = {{178, 114, 0},  {0, 159, 230}, {115, 158, 0}, {66, 228, 240},
                               {167, 121, 204}, {0, 94, 213}, {233, 180, 86}, {0, 0, 0}};

void text(cv::Mat& img, const std::string& s, cv::Point at, double scale, const cv::Scalar& colour,
          int thickness = 1) {
  cv::putText(img, s, at, cv::FONT_HERSHEY_SIMPLEX, scale, colour, thickness, cv::LINE_AA);
}

}  // namespace

bool plots_available() { return true; }

void write_bar_chart(const std::string& path, const std::string& title, const std::string& y_label,
                     const std::vector<std::string>& categories, const std::vector<BarSeries>& series,
                     const std::vector<ReferenceLine>& lines) {
  const int width = std::max(900, 120 + static_cast<int>(categories.size()) * 40 *
                                            std::max<int>(1, static_cast<int>(series.size())));
  const int height = 560, left = 80, right = 30, top = 60, bottom = 130;
  cv::Mat img(height, width, CV_8UC3, cv::Scalar(255, 255, 255));
  const int plot_w = width - left - right, plot_h = height - top - bottom;
  const auto y_of = [&](double v) { return top + static_cast<int>((1.0 - v) * plot_h); };
  text(img, title, {left, 35}, 0.75, {0, 0, 0}, 2);
  // Axis with grid lines every 0.1.
  for (int k = 0; k <= 10; ++k) {
    const int y = y_of(k / 10.0);
    cv::line(img, {left, y}, {left + plot_w, y}, {225, 225, 225}, 1);
    text(img, cv::format("%.1f", k / 10.0), {left - 40, y + 5}, 0.45, {60, 60, 60});
  }
  cv::line(img, {left, top}, {left, top + plot_h}, {0, 0, 0}, 1);
  cv::line(img, {left, top + plot_h}, {left + plot_w, top + plot_h}, {0, 0, 0}, 1);
  text(img, y_label, {8, top - 12}, 0.5, {0, 0, 0});
  const int groups = static_cast<int>(categories.size());
  const int n_series = std::max<int>(1, static_cast<int>(series.size()));
  const double group_w = groups ? static_cast<double>(plot_w) / groups : plot_w;
  const double bar_w = group_w * 0.8 / n_series;
  for (int g = 0; g < groups; ++g) {
    const double x0 = left + g * group_w + group_w * 0.1;
    for (int s = 0; s < static_cast<int>(series.size()); ++s) {
      const auto& values = series[static_cast<std::size_t>(s)].values;
      if (g >= static_cast<int>(values.size()) || values[static_cast<std::size_t>(g)] < 0) continue;
      const double v = std::min(1.0, values[static_cast<std::size_t>(g)]);
      const int xa = static_cast<int>(x0 + s * bar_w), xb = static_cast<int>(x0 + (s + 1) * bar_w) - 2;
      cv::rectangle(img, {xa, y_of(v)}, {xb, top + plot_h}, kPalette[s % 8], cv::FILLED);
      if (series.size() <= 2)
        text(img, cv::format("%.2f", v), {xa, y_of(v) - 4}, 0.4, {0, 0, 0});
    }
    // Category label, rotated by drawing below the axis in two lines if long.
    const std::string& label = categories[static_cast<std::size_t>(g)];
    text(img, label, {static_cast<int>(x0), top + plot_h + 22}, 0.45, {0, 0, 0});
  }
  int legend_y = height - 70;
  for (std::size_t i = 0; i < lines.size(); ++i) {
    const int y = y_of(lines[i].value);
    const cv::Scalar colour = i == 0 ? cv::Scalar(0, 0, 200) : cv::Scalar(90, 90, 90);
    for (int x = left; x < left + plot_w; x += 12) cv::line(img, {x, y}, {x + 6, y}, colour, 2);
    text(img, lines[i].name + cv::format(" %.3f", lines[i].value), {left + plot_w - 260, y - 6}, 0.45, colour);
  }
  int legend_x = left;
  for (std::size_t s = 0; s < series.size(); ++s) {
    cv::rectangle(img, {legend_x, legend_y}, {legend_x + 14, legend_y + 14}, kPalette[s % 8], cv::FILLED);
    text(img, series[s].name, {legend_x + 20, legend_y + 12}, 0.45, {0, 0, 0});
    legend_x += 30 + static_cast<int>(series[s].name.size()) * 9;
    if (legend_x > width - 150) {
      legend_x = left;
      legend_y += 22;
    }
  }
  if (!cv::imwrite(path, img)) throw std::runtime_error(path + ": cannot write PNG");
}

#else

bool plots_available() { return false; }

void write_bar_chart(const std::string& path, const std::string&, const std::string&,
                     const std::vector<std::string>&, const std::vector<BarSeries>&,
                     const std::vector<ReferenceLine>&) {
  throw std::runtime_error(path + ": this bla was built without OpenCV, no figures");
}

#endif

}  // namespace bla::tools
