// image_io.h: encoding final images as PNG / JPEG / WebP (8-bit) or TIFF (float); the encoders
// themselves are in io/image_encoders.h.
#pragma once

#include <cstdint>
#include <string>
#include <vector>

#include "render/image.h"

namespace sw {

// raw_rgba8: straight-alpha RGBA bytes; raw_float: straight-alpha RGBA float32 (little-endian), row 0 on top.
enum class ImageFormat { png, jpeg, webp, tiff_float, raw_rgba8, raw_float };

// Format from a file name's extension (.png, .jpg/.jpeg, .webp, .tif/.tiff, .rgba); throws
// std::invalid_argument naming the extension otherwise.
ImageFormat format_from_path(const std::string& path);
const char* mime_type(ImageFormat f);

// Encodes to memory. PNG keeps straight alpha (bit-exact round trip: decode == to_rgba8), JPEG
// drops alpha (the image over black, quality 1..100), WebP is lossy colour at jpeg_quality with
// lossless alpha, TIFF stores straight float RGBA.
std::vector<unsigned char> encode_image(const Image& img, ImageFormat format, int jpeg_quality = 90);

// Formats that start from straight-alpha RGBA8 (raw_rgba8, png, webp): ranks can
// convert their own pixels and the image is assembled in 8 bits.
bool encodes_from_rgba8(ImageFormat format);
// Encodes straight-alpha RGBA8 (to_rgba8's bytes) in one of those formats; the
// same bytes as encode_image of the image they were converted from.
std::vector<unsigned char> encode_rgba8(std::vector<uint8_t>&& rgba, int width, int height, ImageFormat format,
                                        int jpeg_quality = 90);

// Writes a file; the format comes from the extension.
void write_image(const Image& img, const std::string& path, int jpeg_quality = 90);

}  // namespace sw
