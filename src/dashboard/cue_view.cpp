#include "bla_drone/dashboard/cue_view.h"

#include <opencv2/imgproc.hpp>

#include <string>

namespace bla::dashboard {

cv::Mat render_cue(const eeg::CueFrame& f, int size) {
  cv::Mat img(size, size, CV_8UC3, cv::Scalar(0, 0, 0));
  const cv::Point c(size / 2, size / 2);
  const int arm = size / 6, thick = std::max(2, size / 60);
  if (f.display != eeg::CueFrame::Display::Blank) {
    const cv::Scalar white(255, 255, 255);
    cv::line(img, c - cv::Point(arm, 0), c + cv::Point(arm, 0), white, thick);
    cv::line(img, c - cv::Point(0, arm), c + cv::Point(0, arm), white, thick);
  }
  if (f.display == eeg::CueFrame::Display::Arrow) {
    const cv::Scalar red(0, 0, 255);
    const int len = size / 3;
    cv::Point dir(0, 0);
    switch (f.class_index) {
      case 0: dir = {-1, 0}; break;  // left hand
      case 1: dir = {1, 0}; break;   // right hand
      case 2: dir = {0, 1}; break;   // feet (down)
      case 3: dir = {0, -1}; break;  // tongue (up)
      default: break;
    }
    if (dir == cv::Point(0, 0))
      cv::circle(img, c, len / 2, red, thick * 2);
    else
      cv::arrowedLine(img, c - dir * (len / 2), c + dir * (len / 2), red, thick * 3, cv::LINE_AA, 0, 0.35);
  }
  if (f.run >= 0) {
    std::string text = "run " + std::to_string(f.run + 1);
    if (f.trial >= 0) text += "  trial " + std::to_string(f.trial + 1);
    cv::putText(img, text, cv::Point(8, size - 10), cv::FONT_HERSHEY_SIMPLEX, size / 960.0, cv::Scalar(128, 128, 128), 1,
                cv::LINE_AA);
  }
  return img;
}

}  // namespace bla::dashboard
