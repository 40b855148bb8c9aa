//! World specs: the one string form every command and data file names a world by.
//!
//! - `train:N`, `val:N`, `test:N`: room-plan world N of a split (`procgen`, generator 1);
//! - `buildings:SPLIT:N`: building N of a split (`buildings`, generator 2);
//! - `PATH.yaml` or `PATH.yaml@DEG`: a map_server map, optionally rotated by DEG degrees
//!   about its centre (walls at new angles from the same floor plan).

use crate::mapserver::{load_world, MapError};
use crate::procgen::{ProcgenConfig, Split};
use crate::World;
use std::path::Path;

/// Ceiling height given to map_server maps (2-D maps carry none).
pub const MAP_CEILING_M: f32 = 2.6;

#[derive(Debug, thiserror::Error)]
pub enum SpecError {
    #[error("world `{spec}`: {msg} (expected SPLIT:N, buildings:SPLIT:N or PATH.yaml[@DEG], SPLIT train, val or test)")]
    Syntax { spec: String, msg: String },
    #[error("world `{spec}`: {source}")]
    Map { spec: String, source: MapError },
}

/// Which procedural generator a spec names.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Generator {
    Rooms,
    Buildings,
}

/// A procedural world: a function of its generator, split and index, cheap to make again.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct ProceduralSpec {
    pub generator: Generator,
    pub split: Split,
    pub index: u32,
}

impl ProceduralSpec {
    pub fn world(&self) -> World {
        match self.generator {
            Generator::Rooms => crate::procgen::generate(self.split, self.index, &ProcgenConfig::default()),
            Generator::Buildings => crate::buildings::generate(self.split, self.index),
        }
    }
}

/// A parsed spec.
#[derive(Clone, Debug, PartialEq)]
pub enum WorldSpec {
    Procedural(ProceduralSpec),
    Map { yaml: String, rotation_deg: f64 },
}

impl WorldSpec {
    pub fn parse(spec: &str) -> Result<Self, SpecError> {
        let bad = |msg: &str| SpecError::Syntax { spec: spec.to_string(), msg: msg.to_string() };
        let (path, rot) = match spec.rsplit_once('@') {
            Some((p, r)) if p.ends_with(".yaml") => (p, Some(r)),
            _ => (spec, None),
        };
        if path.ends_with(".yaml") {
            let rotation_deg = match rot {
                Some(r) => r.parse::<f64>().ok().filter(|d| d.is_finite()).ok_or_else(|| bad("rotation after @ must be degrees"))?,
                None => 0.0,
            };
            return Ok(WorldSpec::Map { yaml: path.to_string(), rotation_deg });
        }
        let parts: Vec<&str> = spec.split(':').collect();
        let (generator, split, index) = match parts.as_slice() {
            [s, i] => (Generator::Rooms, *s, *i),
            ["buildings", s, i] => (Generator::Buildings, *s, *i),
            _ => return Err(bad("unknown form")),
        };
        let split = Split::parse(split).ok_or_else(|| bad("unknown split"))?;
        let index = index.parse().map_err(|_| bad("index must be a non-negative integer"))?;
        Ok(WorldSpec::Procedural(ProceduralSpec { generator, split, index }))
    }

    /// The spec's world.
    pub fn world(&self) -> Result<World, SpecError> {
        match self {
            WorldSpec::Procedural(p) => Ok(p.world()),
            WorldSpec::Map { yaml, rotation_deg } => {
                let mut w = load_world(Path::new(yaml), MAP_CEILING_M).map_err(|source| SpecError::Map { spec: yaml.clone(), source })?;
                if *rotation_deg != 0.0 {
                    w = crate::buildings::rotated(&w, rotation_deg.to_radians());
                    w.name = format!("{}@{rotation_deg}", w.name);
                }
                Ok(w)
            }
        }
    }
}

/// Parses and builds a world in one call.
pub fn world(spec: &str) -> Result<World, SpecError> {
    WorldSpec::parse(spec)?.world()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn specs_parse_and_errors_name_the_spec() {
        assert_eq!(WorldSpec::parse("val:3").unwrap(), WorldSpec::Procedural(ProceduralSpec { generator: Generator::Rooms, split: Split::Val, index: 3 }));
        assert_eq!(
            WorldSpec::parse("buildings:test:12").unwrap(),
            WorldSpec::Procedural(ProceduralSpec { generator: Generator::Buildings, split: Split::Test, index: 12 })
        );
        assert_eq!(WorldSpec::parse("a/b.yaml@30").unwrap(), WorldSpec::Map { yaml: "a/b.yaml".into(), rotation_deg: 30.0 });
        assert_eq!(world("val:3").unwrap().name, "procgen-val-0003");
        for bad in ["val", "dev:1", "val:-1", "buildings:val", "x.yaml@north", "rooms:val:1"] {
            let e = WorldSpec::parse(bad).expect_err(bad).to_string();
            assert!(e.contains(&format!("`{bad}`")), "{e}");
        }
        let e = world("/nonexistent/m.yaml").expect_err("missing map").to_string();
        assert!(e.contains("m.yaml"), "{e}");
    }
}
