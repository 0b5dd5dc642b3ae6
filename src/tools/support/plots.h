// Figures of the training reports: grouped bar charts written as PNG with OpenCV, in the
// style of the paper's comparison figures (one bar per family or subject, chance and
// baseline drawn as horizontal lines).
#pragma once

#include <string>
#include <vector>

namespace bla::tools {

struct BarSeries {
  std::string name;            // legend entry
  std::vector<double> values;  // one per category, in [0, 1]; < 0 = missing
};

struct ReferenceLine {
  std::string name;
  double value;  // in [0, 1]
};

// True when PNGs can be written (the tool was built with OpenCV).
bool plots_available();

// Writes a grouped bar chart to `path` (PNG). Throws std::runtime_error naming the file when
// it cannot be written or the tool was built without OpenCV.
void write_bar_chart(const std::string& path, const std::string& title, const std::string& y_label,
                     const std::vector<std::string>& categories, const std::vector<BarSeries>& series,
                     const std::vector<ReferenceLine>& lines = {});

}  // namespace bla::tools
