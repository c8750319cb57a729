// select_test.cpp: choosing a partition method by name, and the argument checks.
#include <gtest/gtest.h>

#include <stdexcept>

#include "partition/partition.h"
#include "partition/testing.h"

namespace sw {
namespace {

// The registry's names and order: protocol/names_test.cpp (against the schema's enum).
TEST(PartitionSelect, EveryNameBuildsItsMethod) {
  ViewFactorization f = test::sheared_factorization(16, 12, 10, 0.4, 0.2);
  PartitionOptions o;
  o.ranks = 4;
  for (const std::string& name : partition_method_names()) {
    PartitionMethod m = PartitionMethod::create(name);
    EXPECT_EQ(m.name, name);
    Partition p = m(f, o);
    EXPECT_EQ(p.method, name);
    EXPECT_EQ(p.ranks(), 4);
  }
  EXPECT_EQ(make_partition("slice", f, o).compositing, Compositing::binary_swap);
  EXPECT_EQ(make_partition("volume", f, o).compositing, Compositing::over);
  EXPECT_EQ(make_partition("sheared", f, o).compositing, Compositing::merge);
  EXPECT_EQ(make_partition("1d", f, o).compositing, Compositing::merge);
  EXPECT_EQ(make_partition("2d", f, o).compositing, Compositing::over_then_merge);
  EXPECT_EQ(make_partition("1d", f, o).pcase, PartitionCase::shallow);  // tan 0.4 < 2/4
  EXPECT_EQ(make_partition("sheared", f, o).pcase, PartitionCase::none);
}

TEST(PartitionSelect, UnknownNameListsTheValidOnes) {
  try {
    PartitionMethod::create("hilbert");
    FAIL() << "no exception";
  } catch (const std::invalid_argument& e) {
    std::string msg = e.what();
    EXPECT_NE(msg.find("hilbert"), std::string::npos);
    for (const std::string& n : partition_method_names()) EXPECT_NE(msg.find(n), std::string::npos) << n;
  }
}

TEST(PartitionSelect, BadArgumentsThrow) {
  ViewFactorization f = test::sheared_factorization(16, 12, 10, 0.4, 0.2);
  PartitionOptions o;
  o.ranks = 0;
  EXPECT_THROW(make_partition("1d", f, o), std::invalid_argument);
  o.ranks = 6;
  o.grid = Grid{4, 2};
  EXPECT_THROW(make_partition("2d", f, o), std::invalid_argument);
  o.grid = Grid{3, 2};
  EXPECT_NO_THROW(make_partition("2d", f, o));
  ViewFactorization none = test::sheared_factorization(0, 12, 10, 0.4, 0.2);
  o.grid.reset();
  EXPECT_THROW(make_partition("1d", none, o), std::invalid_argument);
}

}  // namespace
}  // namespace sw
