#pragma once
// An allocator whose blocks start on a cache line and end on one, so that no other allocation
// shares their first or last line. For the per-partition buffers of the force sweep: two
// threads writing small neighbouring heap blocks (one partition's wall-contact counts right next
// to another's) would otherwise pass a cache line back and forth at every write.
#include <cstddef>
#include <new>

namespace conedem {

inline constexpr std::size_t kCacheLineBytes = 64;

template <class T>
struct LineAllocator {
  using value_type = T;
  LineAllocator() = default;
  template <class U>
  LineAllocator(const LineAllocator<U>&) noexcept {}
  static std::size_t bytes(std::size_t n) {
    return (n * sizeof(T) + kCacheLineBytes - 1) / kCacheLineBytes * kCacheLineBytes;
  }
  T* allocate(std::size_t n) {
    return static_cast<T*>(::operator new(bytes(n), std::align_val_t{kCacheLineBytes}));
  }
  void deallocate(T* p, std::size_t n) noexcept { ::operator delete(p, bytes(n), std::align_val_t{kCacheLineBytes}); }
  template <class U>
  bool operator==(const LineAllocator<U>&) const noexcept {
    return true;
  }
  template <class U>
  bool operator!=(const LineAllocator<U>&) const noexcept {
    return false;
  }
};

}  // namespace conedem
