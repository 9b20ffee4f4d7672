"""checkerpose.detect: image + target → ordered corners (OpenCV, scikit-image). Not yet implemented (issue 4)."""
