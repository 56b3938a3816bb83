//! JSON read with a key given twice in one object refused: serde_json keeps the last value of a repeated key,
//! so `{"lr": 0.001, "lr": 5}` would train at lr 5 without a word.

use serde::de::{Deserialize, Deserializer, MapAccess, SeqAccess, Visitor};
use serde_json::{Map, Number, Value};
use std::collections::BTreeMap;
use std::marker::PhantomData;

/// A JSON value whose objects were read with each key once; a repeated key is an error naming it, at
/// serde_json's line and column.
pub struct UniqueKeys(pub Value);

impl<'de> Deserialize<'de> for UniqueKeys {
    fn deserialize<D: Deserializer<'de>>(d: D) -> Result<Self, D::Error> {
        d.deserialize_any(UniqueKeysVisitor).map(UniqueKeys)
    }
}

/// The visitor of [`UniqueKeys`]: serde_json's own `Value` visitor, with the repeated-key check.
struct UniqueKeysVisitor;

impl<'de> Visitor<'de> for UniqueKeysVisitor {
    type Value = Value;

    fn expecting(&self, f: &mut std::fmt::Formatter) -> std::fmt::Result {
        f.write_str("any JSON value")
    }

    fn visit_bool<E>(self, v: bool) -> Result<Value, E> {
        Ok(Value::Bool(v))
    }

    fn visit_i64<E>(self, v: i64) -> Result<Value, E> {
        Ok(Value::Number(v.into()))
    }

    fn visit_u64<E>(self, v: u64) -> Result<Value, E> {
        Ok(Value::Number(v.into()))
    }

    fn visit_f64<E: serde::de::Error>(self, v: f64) -> Result<Value, E> {
        Number::from_f64(v).map(Value::Number).ok_or_else(|| E::custom(format!("{v} is not a finite number")))
    }

    fn visit_str<E>(self, v: &str) -> Result<Value, E> {
        Ok(Value::String(v.to_string()))
    }

    fn visit_string<E>(self, v: String) -> Result<Value, E> {
        Ok(Value::String(v))
    }

    fn visit_unit<E>(self) -> Result<Value, E> {
        Ok(Value::Null)
    }

    fn visit_seq<A: SeqAccess<'de>>(self, mut seq: A) -> Result<Value, A::Error> {
        let mut items = Vec::new();
        while let Some(UniqueKeys(item)) = seq.next_element()? {
            items.push(item);
        }
        Ok(Value::Array(items))
    }

    fn visit_map<A: MapAccess<'de>>(self, mut map: A) -> Result<Value, A::Error> {
        let mut entries = Map::new();
        while let Some(key) = map.next_key::<String>()? {
            if entries.contains_key(&key) {
                return Err(repeated(&key));
            }
            let UniqueKeys(value) = map.next_value()?;
            entries.insert(key, value);
        }
        Ok(Value::Object(entries))
    }
}

/// A JSON object of `V`s by key, read with each key once (as [`UniqueKeys`]).
pub struct UniqueMap<V>(pub BTreeMap<String, V>);

impl<'de, V: Deserialize<'de>> Deserialize<'de> for UniqueMap<V> {
    fn deserialize<D: Deserializer<'de>>(d: D) -> Result<Self, D::Error> {
        d.deserialize_map(UniqueMapVisitor(PhantomData)).map(UniqueMap)
    }
}

/// The visitor of [`UniqueMap`].
struct UniqueMapVisitor<V>(PhantomData<V>);

impl<'de, V: Deserialize<'de>> Visitor<'de> for UniqueMapVisitor<V> {
    type Value = BTreeMap<String, V>;

    fn expecting(&self, f: &mut std::fmt::Formatter) -> std::fmt::Result {
        f.write_str("a JSON object")
    }

    fn visit_map<A: MapAccess<'de>>(self, mut map: A) -> Result<Self::Value, A::Error> {
        let mut entries = BTreeMap::new();
        while let Some(key) = map.next_key::<String>()? {
            if entries.contains_key(&key) {
                return Err(repeated(&key));
            }
            let value = map.next_value()?;
            entries.insert(key, value);
        }
        Ok(entries)
    }
}

/// The error of a key given twice in one object.
fn repeated<E: serde::de::Error>(key: &str) -> E {
    E::custom(format!("key \"{key}\" is given twice in one object: give each key once"))
}

#[cfg(test)]
mod tests {
    use super::*;

    fn read(text: &str) -> Result<Value, serde_json::Error> {
        serde_json::from_str::<UniqueKeys>(text).map(|v| v.0)
    }

    #[test]
    fn reads_what_serde_json_reads() {
        let text = r#"{"a": [1, -2, 3.5, "x", null, true, {"b": {}}], "c": {"d": 18446744073709551615}}"#;
        assert_eq!(read(text).unwrap(), serde_json::from_str::<Value>(text).unwrap());
    }

    #[test]
    fn a_repeated_key_is_refused_at_its_place_at_any_depth() {
        let err = read("{\"optim\": {\"lr\": 0.001,\n \"lr\": 5}}").unwrap_err();
        assert!(err.to_string().contains("key \"lr\" is given twice"), "{err}");
        assert_eq!(err.line(), 2);
        assert!(read(r#"[{"a": 1}, {"a": 2}]"#).is_ok(), "the same key in two objects is fine");
        assert!(read(r#"[{"a": 1, "a": 2}]"#).is_err());
    }

    #[test]
    fn a_map_reads_its_entries_and_refuses_a_repeated_key() {
        let map = serde_json::from_str::<UniqueMap<u32>>(r#"{"b": 2, "a": 1}"#).unwrap().0;
        assert_eq!(map.into_iter().collect::<Vec<_>>(), [("a".to_string(), 1), ("b".to_string(), 2)]);
        let err = serde_json::from_str::<UniqueMap<u32>>(r#"{"2/1": 2, "2/1": 1}"#).err().unwrap();
        assert!(err.to_string().contains("key \"2/1\" is given twice"), "{err}");
    }
}
