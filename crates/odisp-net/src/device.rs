//! Which burn device runs the network, from a `--device` string.
//!
//! `cpu` (alias `flex`) is burn's pure-Rust CPU backend and the only one in the default build.
//! Builds with the matching cargo feature add `cuda[:N]` (feature `cuda`, NVIDIA CUDA),
//! `wgpu` (feature `wgpu`: Vulkan, Metal or DX12 through wgpu) and `tch[:cuda:N]` (feature `tch`,
//! libtorch; needs a libtorch install, see the `tch` crate). A device this build lacks is an error
//! that names the feature to build with, not a silent fall back to the CPU.

use burn::tensor::Device;

/// A device in words for headers and reports: `flex (CPU)` for the default backend, else the
/// device's own description without burn's `Device<...>` wrapper.
pub fn describe(device: &Device) -> String {
    let debug = format!("{device:?}");
    let inner = debug
        .strip_prefix("Device<")
        .and_then(|s| s.strip_suffix('>'))
        .unwrap_or(&debug);
    match inner {
        "Flex(Cpu)" => "flex (CPU)".to_string(),
        other => other.to_string(),
    }
}

/// Device kinds compiled into this build, for `--help` and error messages.
pub fn compiled() -> Vec<&'static str> {
    let mut v = vec!["cpu"];
    if cfg!(feature = "cuda") {
        v.push("cuda[:N]");
    }
    if cfg!(feature = "wgpu") {
        v.push("wgpu");
    }
    if cfg!(feature = "tch") {
        v.push("tch[:cuda:N]");
    }
    v
}

fn index(spec: &str, rest: Option<&str>) -> Result<usize, String> {
    match rest {
        None => Ok(0),
        Some(n) => n
            .parse()
            .map_err(|_| format!("--device {spec}: `{n}` is not a device index (e.g. cuda:0)")),
    }
}

fn missing(spec: &str, feature: &str) -> String {
    format!(
        "--device {spec}: this odisp was built without the `{feature}` feature (devices here: {}); rebuild with `cargo build --release --features {feature}`",
        compiled().join(", ")
    )
}

/// Parse a `--device` value.
/// The device a `--device` name means; a name this build lacks is an error naming the feature.
pub fn parse_device(spec: &str) -> crate::error::Result<Device> {
    device_of(spec).map_err(crate::error::NetError::Invalid)
}

fn device_of(spec: &str) -> Result<Device, String> {
    let lower = spec.trim().to_ascii_lowercase();
    let (kind, rest) = match lower.split_once(':') {
        Some((k, r)) => (k, Some(r)),
        None => (lower.as_str(), None),
    };
    match kind {
        "cpu" | "flex" => match rest {
            None => Ok(Device::flex()),
            Some(_) => Err(format!("--device {spec}: the CPU device takes no index")),
        },
        "cuda" => {
            let i = index(spec, rest)?;
            #[cfg(feature = "cuda")]
            return Ok(Device::cuda(i));
            #[cfg(not(feature = "cuda"))]
            {
                let _ = i;
                Err(missing(spec, "cuda"))
            }
        }
        "wgpu" => {
            if rest.is_some() {
                return Err(format!(
                    "--device {spec}: wgpu picks its adapter itself (CUBECL_WGPU_DEFAULT_DEVICE overrides it)"
                ));
            }
            #[cfg(feature = "wgpu")]
            return Ok(Device::wgpu(burn::tensor::DeviceKind::DefaultDevice));
            #[cfg(not(feature = "wgpu"))]
            Err(missing(spec, "wgpu"))
        }
        "tch" | "libtorch" => {
            let cuda = match rest {
                None => None,
                Some(r) => match r.split_once(':') {
                    Some(("cuda", n)) => Some(index(spec, Some(n))?),
                    None if r == "cuda" => Some(0),
                    _ => {
                        return Err(format!(
                            "--device {spec}: expected tch, tch:cuda or tch:cuda:N"
                        ))
                    }
                },
            };
            #[cfg(feature = "tch")]
            #[allow(deprecated)]
            return Ok(match cuda {
                None => Device::libtorch(),
                Some(i) => Device::libtorch_cuda(i),
            });
            #[cfg(not(feature = "tch"))]
            {
                let _ = cuda;
                Err(missing(spec, "tch"))
            }
        }
        _ => Err(format!(
            "--device {spec}: unknown device; expected one of {}",
            compiled().join(", ")
        )),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn cpu_parses_and_the_rest_say_what_is_wrong() {
        assert!(parse_device("cpu").is_ok());
        assert!(parse_device("FLEX").is_ok());
        assert!(parse_device("cpu:1")
            .unwrap_err()
            .to_string()
            .contains("no index"));
        assert!(parse_device("npu")
            .unwrap_err()
            .to_string()
            .contains("unknown device"));
        assert!(parse_device("cuda:x")
            .unwrap_err()
            .to_string()
            .contains("not a device index"));
        assert!(parse_device("tch:gpu")
            .unwrap_err()
            .to_string()
            .contains("tch:cuda"));
        #[cfg(not(feature = "cuda"))]
        assert!(parse_device("cuda:0")
            .unwrap_err()
            .to_string()
            .contains("--features cuda"));
        #[cfg(not(feature = "wgpu"))]
        assert!(parse_device("wgpu")
            .unwrap_err()
            .to_string()
            .contains("--features wgpu"));
        #[cfg(not(feature = "tch"))]
        assert!(parse_device("tch")
            .unwrap_err()
            .to_string()
            .contains("--features tch"));
    }
}
