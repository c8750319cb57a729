// default_init_allocator.h: a vector allocator whose resize does not zero what it adds, for
// buffers a writer fills whole right after sizing them (the final image, a module store's slices).
#pragma once

#include <memory>
#include <new>
#include <utility>

namespace sw {

// std::allocator, but a vector's resize or size constructor without a value leaves the
// new elements uninitialized (default-initialized) instead of zeroing them.
template <class T>
struct DefaultInitAllocator : std::allocator<T> {
  template <class U>
  struct rebind {
    using other = DefaultInitAllocator<U>;
  };
  DefaultInitAllocator() = default;
  template <class U>
  DefaultInitAllocator(const DefaultInitAllocator<U>&) noexcept {}
  template <class U>
  void construct(U* p) noexcept {
    ::new (static_cast<void*>(p)) U;
  }
  template <class U, class... Args>
  void construct(U* p, Args&&... args) {
    ::new (static_cast<void*>(p)) U(std::forward<Args>(args)...);
  }
};

}  // namespace sw
