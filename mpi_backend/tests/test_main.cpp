// test_main.cpp: GoogleTest entry point for the unit tests beside the code (src/**/*_test.cpp).
#include <gtest/gtest.h>

int main(int argc, char** argv) {
  ::testing::InitGoogleTest(&argc, argv);
  return RUN_ALL_TESTS();
}
