// shared_page.cpp: rank 0 creates, every rank maps, the name goes once all have it.
#include "pool/shared_page.h"

#include <fcntl.h>
#include <sys/mman.h>
#include <unistd.h>

#include <cerrno>
#include <cstdint>
#include <cstring>
#include <vector>

namespace sw {

SharedPage& SharedPage::operator=(SharedPage&& o) noexcept {
  if (this != &o) {
    if (data_) ::munmap(data_, bytes_);
    data_ = o.data_, bytes_ = o.bytes_;
    o.data_ = nullptr;
  }
  return *this;
}

SharedPage::~SharedPage() {
  if (data_) ::munmap(data_, bytes_);
}

void* SharedPage::release() {
  void* p = data_;
  data_ = nullptr;
  return p;
}

SharedPage map_shared_page(Communicator& comm, const std::string& name_at_root, size_t bytes, std::string* error) {
  const bool root = comm.rank() == 0;
  std::vector<uint8_t> wire(name_at_root.begin(), name_at_root.end());
  comm.broadcast(wire, 0);  // rank 0's name to every rank
  const std::string name(wire.begin(), wire.end());
  int fd = -1;
  int failed_errno = 0;
  if (root) {
    fd = ::shm_open(name.c_str(), O_CREAT | O_EXCL | O_RDWR, 0600);
    if (fd < 0) {
      failed_errno = errno;
    } else if (::ftruncate(fd, static_cast<off_t>(bytes)) != 0) {
      failed_errno = errno;
      ::close(fd);
      fd = -1;
    }
  }
  comm.barrier();  // the object exists before the others open it
  if (!root) {
    fd = ::shm_open(name.c_str(), O_RDWR, 0600);
    if (fd < 0) failed_errno = errno;
  }
  void* page = fd >= 0 ? ::mmap(nullptr, bytes, PROT_READ | PROT_WRITE, MAP_SHARED, fd, 0) : MAP_FAILED;
  if (fd >= 0 && page == MAP_FAILED) failed_errno = errno;
  if (fd >= 0) ::close(fd);
  const int64_t failed = comm.allreduce(int64_t(page == MAP_FAILED ? 1 : 0), ReduceOp::max);
  comm.barrier();  // every rank has mapped it (or failed): the name is no longer needed
  if (root) ::shm_unlink(name.c_str());
  comm.barrier();  // and it is gone when any rank returns
  if (failed) {
    if (page != MAP_FAILED) ::munmap(page, bytes);
    if (error) *error = failed_errno ? std::strerror(failed_errno) : std::string();
    return {};
  }
  return SharedPage(page, bytes);
}

}  // namespace sw
