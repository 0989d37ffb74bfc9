//! One `--device auto|cpu|cuda:N` parser for every subcommand.
use crate::error::{Error, Result};
use tch::Device;

pub fn parse_device(s: &str) -> Result<Device> {
    match s {
        "auto" => Ok(Device::cuda_if_available()),
        "cpu" => Ok(Device::Cpu),
        "cuda" => cuda(0),
        _ => match s.strip_prefix("cuda:").and_then(|n| n.parse::<usize>().ok()) {
            Some(n) => cuda(n),
            None => Err(Error::config("device", format!("{s:?} is not auto, cpu, cuda or cuda:N"))),
        },
    }
}

fn cuda(n: usize) -> Result<Device> {
    if !tch::Cuda::is_available() {
        return Err(Error::config(
            "device",
            format!("cuda:{n} requested but CUDA is not available (libtorch sees {} devices)", tch::Cuda::device_count()),
        ));
    }
    if n as i64 >= tch::Cuda::device_count() {
        return Err(Error::config("device", format!("cuda:{n} requested, {} devices present", tch::Cuda::device_count())));
    }
    Ok(Device::Cuda(n))
}
