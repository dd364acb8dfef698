-- A domain's key width, as sled layout 5 keeps it
-- (migrations/sled/0005-domain-key-width.md): NULL until fixed by the
-- domain's definition or its first policy counted.
ALTER TABLE domains ADD COLUMN key_width smallint;

-- A domain with feature names has as many values a key.
UPDATE domains SET key_width = cardinality(feature_names)
WHERE cardinality(feature_names) > 0;

-- Any other takes the width of its evidence's keys (sled's key encoding:
-- a length byte first) when they have one; a domain whose keys have several
-- widths stays NULL and takes keys of any width, as it did.
UPDATE domains d SET key_width = w.width
FROM (
    SELECT domain_id, min(get_byte(key, 0)) AS width
    FROM evidence
    GROUP BY domain_id
    HAVING min(get_byte(key, 0)) = max(get_byte(key, 0))
) w
WHERE d.id = w.domain_id AND d.key_width IS NULL;
